//! `pantograph estimate`: the observer's live disturbance estimate.

use std::time::Duration;

use anyhow::Result;
use panto_bus::node::{is_set, shutdown_flag};
use panto_protocol::{keys, Estimate};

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
    let shutdown = shutdown_flag()?;
    let mut sub = client
        .bus
        .subscriber::<Estimate>(&keys::estimate(&client.robot), 1024)?;
    let mut last_print = std::time::Instant::now() - Duration::from_secs(1);
    while !is_set(&shutdown) {
        if let (Some(e), _) = sub.latest() {
            if last_print.elapsed() >= Duration::from_millis(100) {
                print_estimate(&e, args.json);
                last_print = std::time::Instant::now();
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}
