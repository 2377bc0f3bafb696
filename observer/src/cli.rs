//! The `observer` program: its flags and what it does with them, shared by the `observer` binary
//! and `pantograph node observer` (how `pantograph up` and `demo` start the node from one
//! executable).

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use panto_bus::node::NodeArgs;
use panto_model::Config;

/// Joint-space and task-space disturbance observer of one pantograph.
#[derive(Debug, Clone, Parser)]
#[command(name = "observer", version, about)]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
}

/// Runs the node with `args` until SIGINT/SIGTERM; an error is one line on stderr.
pub fn main(args: Args) -> ExitCode {
    match try_main(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("observer: error: {e:#}");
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
        &shutdown,
    )?;
    bus.close()?;
    Ok(())
}
