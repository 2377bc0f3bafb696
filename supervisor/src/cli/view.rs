//! `pantograph view`: serve a running robot to Foxglove or Lichtblick over the Foxglove
//! WebSocket protocol, live, with its gains and circles settable from the viewer.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};
use panto_protocol::{ConfigRequest, Node};
use panto_supervisor::supervise::Supervisor;
use panto_supervisor::view::frames::{parse_rate, Rate};
use panto_supervisor::view::{View, ViewOptions};

use super::{load_config_file, BusArgs};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// Where viewers connect (port 0: any free port, printed).
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "HOST:PORT")]
    listen: String,
    /// Messages per second and channel at most (each window keeps its smallest and largest
    /// sample), or `full` for every sample.
    #[arg(long, default_value = "200Hz", value_parser = parse_rate)]
    rate: Rate,
    /// The robot's configuration (TOML), for the linkage's links and the control rate;
    /// default: the embedded deploy/robot.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let (host, port) = args
        .listen
        .rsplit_once(':')
        .and_then(|(h, p)| {
            Some((
                h.trim_matches(['[', ']']).to_string(),
                p.parse::<u16>().ok()?,
            ))
        })
        .ok_or_else(|| {
            anyhow!(
                "--listen {}: give HOST:PORT, e.g. 127.0.0.1:8765",
                args.listen
            )
        })?;
    let config = load_config_file(args.config.as_deref())?;
    let client = args.bus.client()?;
    let mut supervisor = Supervisor::new().context("waiting on signals")?;
    // The running controller's rate, when it answers (the file's otherwise).
    let period_s = match client.config(ConfigRequest::unchanged()) {
        Ok(reply) if reply.rate_hz > 0.0 => 1.0 / reply.rate_hz,
        Ok(_) => config.control.period_s(),
        Err(e) => {
            tracing::warn!(
                "{e}: the view starts without the controller (parameters and services wait for it)"
            );
            config.control.period_s()
        }
    };
    let robot = client.robot.clone();
    let alive = client.alive().unwrap_or_default();
    let probe = client.for_robot(&robot);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("view-ws")
        .enable_all()
        .build()
        .context("the view's runtime")?;
    let options = ViewOptions {
        host,
        port,
        rate: args.rate,
        links: config.robot.links,
        period_s,
    };
    let view = View::start(client, &options, runtime.handle())?;
    // Ready only once the subscription is routed where the nodes publish: a query to each
    // alive node follows the declaration over the same links (as `record` does).
    for node in alive.iter().filter(|n| **n != Node::Controller) {
        let _ = probe.stats(*node);
    }
    println!(
        "view: ws://{} (Foxglove WebSocket, foxglove.sdk.v1), robot {robot}, {} per channel; Ctrl-C to stop",
        view.addr(),
        args.rate
    );
    std::io::stdout().flush().ok();
    supervisor.wait_stop(None);
    let stats = view.stop();
    println!("{}", serde_json::to_string(&stats)?);
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    Ok(())
}
