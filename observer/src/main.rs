//! `observer`: the disturbance observer on the bus. Thin: parse flags, load the
//! configuration, open the session, run the node until SIGINT/SIGTERM.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use panto_bus::node::NodeArgs;
use panto_model::Config;

/// Joint-space and task-space disturbance observer of one pantograph.
#[derive(Parser)]
#[command(name = "observer", version, about)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> ExitCode {
    panto_bus::node::init_tracing();
    match try_main(Args::parse()) {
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
    panto_observer::node::run(
        &bus,
        &config,
        &args.node.robot,
        args.node.stepping,
        &shutdown,
    )?;
    bus.close()?;
    Ok(())
}
