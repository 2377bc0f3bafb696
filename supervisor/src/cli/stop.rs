//! `pantograph stop`: zero current (in lockstep the plant coasts to rest, then the simulation
//! pauses).

use anyhow::{bail, Result};
use panto_protocol::TrajectoryCommand;

use super::BusArgs;

pub fn run(args: BusArgs) -> Result<()> {
    let ack = args.client()?.trajectory(TrajectoryCommand::Stop)?;
    if !ack.accepted {
        bail!("stop refused: {}", ack.reason);
    }
    println!("stopped");
    Ok(())
}
