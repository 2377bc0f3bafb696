//! `pantograph logs --host H --node N [--follow]`: a node's output as its host agent kept it.

use std::io::Write;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use panto_supervisor::deployment::{self, Agents};

use super::SessionArgs;

/// How often `--follow` asks for new lines.
const FOLLOW_EVERY: Duration = Duration::from_millis(250);

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    session: SessionArgs,
    /// The host whose agent runs the node.
    #[arg(long)]
    host: String,
    /// The node's program: plant-sim, observer or controller.
    #[arg(long)]
    node: String,
    /// Keep printing new lines until Ctrl-C.
    #[arg(long)]
    follow: bool,
}

pub fn run(args: Args) -> Result<()> {
    panto_protocol::keys::validate_host_name(&args.host).context("--host")?;
    let stop = panto_runtime::signals::shutdown_flag().context("waiting on signals")?;
    let bus = panto_bus::Bus::open(&args.session.options()?).context("opening the session")?;
    let agents = Agents {
        bus: Arc::new(bus),
        timeout: Duration::from_secs(5),
    };
    let mut from = 0;
    let mut out = std::io::stdout().lock();
    loop {
        let reply = agents.logs(&args.host, &args.node, from)?;
        if reply.dropped > 0 {
            writeln!(out, "[{} lines no longer kept]", reply.dropped)?;
        }
        for line in &reply.lines {
            // A node's output is the network's: never let it drive this terminal.
            writeln!(out, "{}", deployment::printable(line))?;
        }
        out.flush()?;
        from = reply.next;
        // A full page may have more behind it: ask until nothing new comes.
        if !reply.lines.is_empty() {
            continue;
        }
        if !args.follow || panto_runtime::signals::is_set(&stop) {
            return Ok(());
        }
        std::thread::sleep(FOLLOW_EVERY);
        if panto_runtime::signals::is_set(&stop) {
            return Ok(());
        }
    }
}
