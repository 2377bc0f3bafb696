//! `plant-sim`: the simulated pantograph on the bus. Thin: parse flags, load the
//! configuration, open the session, run the node until SIGINT/SIGTERM.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use panto_bus::node::NodeArgs;
use panto_model::units::parse_point_m;
use panto_model::Config;
use panto_plant_sim::node::{run, PlantNodeOptions};

/// Simulated five-bar pantograph with encoder and PSD emulation.
#[derive(Parser)]
#[command(name = "plant-sim", version, about)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Seed of the PSD noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Start position of the end effector, e.g. 15mm,65mm (default: trajectory.center_m).
    #[arg(long, value_parser = parse_point_m)]
    start: Option<[f64; 2]>,
}

fn main() -> ExitCode {
    panto_bus::node::init_tracing();
    match try_main(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn try_main(args: Args) -> Result<()> {
    panto_protocol::keys::validate_robot_id(&args.node.robot)?;
    let config = Config::load_or_default(args.node.config.as_deref())?;
    let (bus, shutdown) = panto_bus::node::open_session(&args.node)?;
    let options = PlantNodeOptions {
        start_position_m: args.start.unwrap_or(config.trajectory.center_m),
        config,
        robot: args.node.robot.clone(),
        stepping: args.node.stepping,
        seed: args.seed,
    };
    run(&bus, &options, &shutdown)?;
    bus.close()?;
    Ok(())
}
