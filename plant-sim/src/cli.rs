//! The `plant-sim` program: its flags and what it does with them, shared by the `plant-sim` binary
//! and `pantograph node plant-sim` (how `pantograph up` and `demo` start the node from one
//! executable).

use std::process::ExitCode;

use crate::node::{run, PlantNodeOptions};
use clap::Parser;
use panto_model::units::parse_point_m;
use panto_model::Config;
use panto_runtime::args::NodeArgs;

/// Simulated five-bar pantograph with encoder and PSD emulation.
#[derive(Debug, Clone, Parser)]
#[command(name = "plant-sim", version, about)]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Seed of the PSD noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Start position of the end effector, e.g. 15mm,65mm (default: trajectory.center_m).
    #[arg(long, value_parser = parse_point_m)]
    pub start: Option<[f64; 2]>,
    /// An e-stop input: pressed while this file exists and does not begin with `0` (a GPIO
    /// value file, or `touch`); zero torque whatever the bus says, until released and reset.
    #[arg(long, value_name = "FILE")]
    pub estop_file: Option<std::path::PathBuf>,
}

/// Runs the node with `args` until SIGINT/SIGTERM; an error is one line on stderr.
pub fn main(args: Args) -> ExitCode {
    let load = || {
        let config = Config::load_or_default(args.node.config.as_deref())?;
        // Before the session opens, on the loop's thread: zenoh's threads inherit them.
        crate::node::apply_realtime(&config);
        Ok::<_, anyhow::Error>(config)
    };
    panto_bus::node::run_program("plant-sim", &args.node, load, |bus, config, shutdown| {
        let options = PlantNodeOptions {
            start_position_m: args.start.unwrap_or(config.trajectory.center_m),
            config,
            robot: args.node.robot.clone(),
            stepping: args.node.stepping,
            seed: args.seed,
            estop_file: args.estop_file.clone(),
        };
        run(bus, &options, shutdown).map_err(anyhow::Error::from)
    })
}
