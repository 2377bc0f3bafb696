//! `pantograph launch --manifest FILE`: a whole deployment through the host agents (see
//! [`panto_supervisor::deployment`]).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Result};
use panto_protocol::AgentStatus;
use panto_supervisor::deployment::{self, Agents};
use panto_supervisor::manifest::Program;

use super::load_manifest;
use super::SessionArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    session: SessionArgs,
    /// Launch manifest (deploy/*.toml); each host that runs nodes needs its agent.
    #[arg(long, value_name = "FILE")]
    manifest: PathBuf,
    /// Stop the deployment instead: the controller first, so that the plant brakes on its
    /// watchdog, then every other node.
    #[arg(long, conflicts_with = "status")]
    stop: bool,
    /// Show what every agent runs, and start nothing.
    #[arg(long)]
    status: bool,
    /// Seconds to wait for each agent's answer, and for the robot to be ready after a launch.
    #[arg(long, default_value_t = 60.0)]
    timeout_s: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let loaded = load_manifest(&args.manifest)?;
    let timeout = Duration::try_from_secs_f64(args.timeout_s)
        .map_err(|_| anyhow!("--timeout-s: {} is not a duration", args.timeout_s))?;
    let robot = args.session.client(&loaded.manifest.robot)?;
    let agents = Agents {
        bus: Arc::clone(&robot.bus),
        timeout,
    };
    let statuses = if args.stop {
        deployment::stop(&loaded, &agents)
    } else if args.status {
        deployment::status(&loaded, &agents)
    } else {
        for (name, host) in &loaded.manifest.hosts {
            if host.nodes.contains(&Program::Router) {
                eprintln!("pantograph launch: host {name}: zenohd is not launched by its agent (it runs as its own service, and the agents reach `launch` through it)");
            }
        }
        deployment::launch(&loaded, &agents, &robot, timeout)
    }
    .map_err(|e| anyhow!(e))?;
    print(&loaded.manifest.robot, &statuses, args.json);
    Ok(())
}

fn print(robot: &str, statuses: &[AgentStatus], json: bool) {
    if json {
        println!(
            "{}",
            serde_json::json!({ "robot": robot, "hosts": statuses })
        );
    } else {
        print!("{}", deployment::table(statuses));
    }
}
