//! `pantograph estimate`: the observer's live disturbance estimate.

use std::time::Duration;

use anyhow::{Context, Result};
use panto_protocol::{keys, Estimate};

use panto_supervisor::supervise::Supervisor;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long)]
    json: bool,
    /// Keep printing (about 10 per second) until Ctrl-C.
    #[arg(long)]
    follow: bool,
}

fn print_estimate(e: &Estimate, json: bool) {
    if json {
        println!("{}", serde_json::to_string(e).unwrap_or_default());
    } else {
        println!(
            "k {:>9}  valid {:<5}  joint d̂ [{:+.3e}, {:+.3e}] N·m  task F̂ [{:+.3e}, {:+.3e}] N",
            e.header.seq,
            e.valid,
            e.joint_disturbance_nm[0],
            e.joint_disturbance_nm[1],
            e.task_disturbance_n[0],
            e.task_disturbance_n[1]
        );
    }
}

pub fn run(args: Args) -> Result<()> {
    let client = args.bus.client()?;
    if !args.follow {
        print_estimate(&client.estimate()?, args.json);
        return Ok(());
    }
    let mut supervisor = Supervisor::new().context("waiting on signals")?;
    let mut sub = client
        .bus
        .subscriber::<Estimate>(&keys::estimate(&client.robot), 1024)?;
    // About ten a second, the newest each time, until Ctrl-C.
    while !supervisor.wait_stop(Some(Duration::from_millis(100))) {
        if let (Some(e), _) = sub.latest() {
            print_estimate(&e, args.json);
        }
    }
    Ok(())
}
