//! `pantograph hold`: hold the end effector at a point.

use anyhow::{bail, Result};
use panto_model::units::parse_point_m;
use panto_protocol::TrajectoryCommand;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// Point x,y, e.g. 15mm,65mm.
    #[arg(long, value_parser = parse_point_m, default_value = "15mm,65mm")]
    at: [f64; 2],
}

pub fn run(args: Args) -> Result<()> {
    let ack = args.bus.client()?.trajectory(TrajectoryCommand::Hold {
        position_m: args.at,
    })?;
    if !ack.accepted {
        bail!("hold refused: {}", ack.reason);
    }
    println!(
        "holding at ({:.3}, {:.3}) mm",
        args.at[0] * 1e3,
        args.at[1] * 1e3
    );
    Ok(())
}
