//! `pantograph dob`: disturbance observer compensation on or off.

use anyhow::Result;
use panto_protocol::ConfigRequest;

use super::mode::configure;
use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// on or off.
    #[arg(value_parser = ["on", "off"])]
    state: String,
}

pub fn run(args: Args) -> Result<()> {
    configure(
        &args.bus.client()?,
        ConfigRequest {
            dob: Some(args.state == "on"),
            ..ConfigRequest::unchanged()
        },
    )
}
