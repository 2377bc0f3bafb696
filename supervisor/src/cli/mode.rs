//! `pantograph mode`: measure in joint space (encoders) or task space (PSD).

use anyhow::{bail, Result};
use panto_protocol::{ConfigRequest, Measurement};
use panto_supervisor::client::Client;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// joint or task.
    #[arg(value_parser = ["joint", "task"])]
    measurement: String,
}

pub fn run(args: Args) -> Result<()> {
    let measurement = match args.measurement.as_str() {
        "joint" => Measurement::Joint,
        _ => Measurement::Task,
    };
    configure(
        &args.bus.client()?,
        ConfigRequest {
            measurement: Some(measurement),
            ..ConfigRequest::unchanged()
        },
    )
}

/// Sends `request` and prints the controller's configuration after it.
pub fn configure(client: &Client, request: ConfigRequest) -> Result<()> {
    let reply = client.config(request)?;
    if !reply.accepted {
        bail!("refused: {}", reply.reason);
    }
    let m = match reply.measurement {
        Measurement::Joint => "joint",
        Measurement::Task => "task",
    };
    println!(
        "measurement {m}, DOB {}, Kp {} 1/s², Kv {} 1/s",
        if reply.dob { "on" } else { "off" },
        reply.kp_per_s2,
        reply.kv_per_s
    );
    Ok(())
}
