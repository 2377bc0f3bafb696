//! The `controller` program: its flags and what it does with them, shared by the `controller` binary
//! and `pantograph node controller` (how `pantograph up` and `demo` start the node from one
//! executable).

use std::process::ExitCode;

use crate::{Case, Mode};
use anyhow::Result;
use clap::Parser;
use panto_bus::node::NodeArgs;
use panto_model::Config;

/// IK integrator and control laws of one pantograph (the paper's four cases).
#[derive(Debug, Clone, Parser)]
#[command(name = "controller", version, about)]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Initial case: joint-pd, joint-dob, task-pd or task-dob.
    #[arg(long, default_value = "task-dob", value_parser = parse_case)]
    pub case: Mode,
    /// Fault tests only: start even when another controller of the robot is alive (the
    /// plant then refuses to follow either).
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
    match try_main(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("controller: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn try_main(args: Args) -> Result<()> {
    panto_protocol::keys::validate_robot_id(&args.node.robot)?;
    let config = Config::load_or_default(args.node.config.as_deref())?;
    let (bus, shutdown) = panto_bus::node::open_session(&args.node)?;
    crate::node::run(
        &bus,
        &config,
        &args.node.robot,
        args.node.stepping,
        args.case,
        !args.allow_second_controller,
        &shutdown,
    )?;
    bus.close()?;
    Ok(())
}
