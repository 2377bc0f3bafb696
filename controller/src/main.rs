//! `controller`: the pantograph controller on the bus. Thin: parse flags, load the
//! configuration, open the session, run the node until SIGINT/SIGTERM.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use panto_bus::node::NodeArgs;
use panto_controller::{Case, Mode};
use panto_model::Config;

/// IK integrator and control laws of one pantograph (the paper's four cases).
#[derive(Parser)]
#[command(name = "controller", version, about)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Initial case: joint-pd, joint-dob, task-pd or task-dob.
    #[arg(long, default_value = "task-dob", value_parser = parse_case)]
    case: Mode,
    /// Fault tests only: start even when another controller of the robot is alive (the
    /// plant then refuses to follow either).
    #[arg(long, hide = true)]
    allow_second_controller: bool,
}

fn parse_case(s: &str) -> Result<Mode, String> {
    Case::from_name(s)
        .map(Case::mode)
        .ok_or_else(|| format!("unknown case {s:?}; one of joint-pd, joint-dob, task-pd, task-dob"))
}

fn main() -> ExitCode {
    panto_bus::node::init_tracing();
    match try_main(Args::parse()) {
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
    panto_controller::node::run(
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
