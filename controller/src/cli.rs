//! The `controller` program: its flags and what it does with them, shared by the `controller` binary
//! and `pantograph node controller` (how `pantograph up` and `demo` start the node from one
//! executable).

use std::process::ExitCode;

use crate::{Case, Mode};
use anyhow::Result;
use clap::Parser;
use panto_model::Config;
use panto_runtime::args::NodeArgs;

/// IK integrator and control laws of one pantograph (the paper's four cases).
#[derive(Debug, Clone, Parser)]
#[command(name = "controller", version, about)]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Initial case: joint-pd, joint-dob, task-pd or task-dob.
    #[arg(long, default_value = "task-dob", value_parser = parse_case)]
    pub case: Mode,
    /// Skip the start-up check for another controller of the robot: fault tests (the plant
    /// then refuses to follow either), and the launcher of `up`, `demo` and `bench`, whose
    /// fresh loopback mesh (free ports, announced once ready) holds no other controller.
    #[arg(long, hide = true)]
    pub allow_second_controller: bool,
}

fn parse_case(s: &str) -> Result<Mode, String> {
    Case::from_name(s)
        .map(Case::mode)
        .ok_or_else(|| format!("unknown case {s:?}; one of joint-pd, joint-dob, task-pd, task-dob"))
}

/// Runs the node with `args` until SIGINT/SIGTERM; an error is one line on stderr.
pub fn main(args: Args) -> ExitCode {
    let load = || {
        let config = Config::load_or_default(args.node.config.as_deref())?;
        // Before the session opens, on the loop's thread: zenoh's threads inherit them.
        crate::node::apply_realtime(&config);
        Ok::<_, anyhow::Error>(config)
    };
    panto_bus::node::run_program("controller", &args.node, load, |bus, config, shutdown| {
        let exclusive = !args.allow_second_controller;
        let (robot, stepping) = (&args.node.robot, args.node.stepping);
        crate::node::run(
            bus, &config, robot, stepping, args.case, exclusive, shutdown,
        )
        .map_err(anyhow::Error::from)
    })
}
