//! `pantograph conformance`: the conformance kit against one running node (see
//! [`panto_supervisor::conformance`]).

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use panto_model::units::parse_time_s;
use panto_protocol::{Node, Stepping};
use panto_supervisor::client::ClientError;
use panto_supervisor::conformance::{self, check, Target};

use super::{load_config_file, BusArgs};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// The role of the node under test: plant, observer or controller. The kit plays the
    /// others.
    #[arg(long, value_name = "ROLE")]
    role: Node,
    /// The stepping the node was started with.
    #[arg(long, default_value_t = Stepping::Lockstep)]
    stepping: Stepping,
    /// The robot configuration the node runs (its rate, watchdog and step timeout); default:
    /// the embedded one.
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
    /// How long the node has to come up, e.g. 30s.
    #[arg(long, value_name = "TIME", default_value = "30s", value_parser = parse_time_s)]
    wait: f64,
    /// Print the report as one JSON object: {"role", "stepping", "obligations": [{"id",
    /// "clause", "passed", "detail"}]}.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let config = load_config_file(args.config.as_deref())?;
    let wait = Duration::from_secs_f64(args.wait);
    // The node may still be starting: nothing listens yet. Connect again until it does.
    let deadline = Instant::now() + wait;
    let mut target = Target {
        robot: args.bus.robot().to_string(),
        role: args.role,
        stepping: args.stepping,
        config,
        wait,
    };
    let client = loop {
        match args.bus.client() {
            Ok(client) => break Some(client),
            Err(e) if unreachable(&e) && Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(100))
            }
            Err(e) if unreachable(&e) => break None,
            Err(e) => return Err(e),
        }
    };
    let report = match client {
        Some(client) => {
            target.wait = deadline.saturating_duration_since(Instant::now());
            check(&client.bus, &target)?
        }
        None => conformance::unreachable(
            &target,
            &format!(
                "nothing answered at the endpoint within {:.0} s",
                wait.as_secs_f64()
            ),
        ),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.text());
    }
    if !report.passed() {
        let failed: Vec<&str> = report
            .obligations
            .iter()
            .filter(|o| !o.passed)
            .map(|o| o.id)
            .collect();
        bail!("not conformant: {} failed", failed.join(", "));
    }
    Ok(())
}

/// Nothing listens at the endpoint (yet).
fn unreachable(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<ClientError>(),
        Some(ClientError::Unreachable { .. })
    )
}
