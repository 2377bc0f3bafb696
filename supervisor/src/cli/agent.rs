//! `pantograph agent --host NAME`: this host's agent for `pantograph launch` (see
//! [`panto_agent`]). It waits for the router at start, and prints its ready line
//! once a launch can reach it. It refuses to serve without mutual TLS unless told `--insecure`.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use panto_agent::part::NodeSession;
use panto_agent::{state, Agent, AgentOptions, Programs};
use panto_supervisor::identities::agent_identity;

use super::SessionArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    session: SessionArgs,
    /// This host's name in the manifests (`[hosts.<name>]`): the agent runs that part only.
    #[arg(long)]
    host: String,
    /// Serve over a session without mutual TLS (plain TCP: anyone who reaches the router can
    /// then launch and stop this host's nodes). Only on a network you trust, or on loopback.
    #[arg(long)]
    insecure: bool,
    /// A Zenoh configuration (JSON5) of this host's for every node it starts; their router
    /// endpoints and certificates are this agent's (--connect, --tls) either way.
    #[arg(long, value_name = "FILE")]
    node_zenoh: Option<PathBuf>,
    /// Folder where each launch's robot configuration and node logs are written (created
    /// 0700; default: systemd's StateDirectory, else $XDG_STATE_HOME/pantograph/agent-<host>,
    /// else ~/.local/state/pantograph/agent-<host>).
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// Run the standalone node binaries in this folder (default: this executable runs them,
    /// as `pantograph node ...`; PANTOGRAPH_BIN_DIR sets a folder too).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Seconds a node gets to stop after SIGTERM before it is killed.
    #[arg(long, default_value_t = 3.0)]
    grace_s: f64,
}

pub fn run(args: Args) -> Result<()> {
    panto_protocol::keys::validate_host_name(&args.host).context("--host")?;
    // A daemon: it may start before the router (machines boot in any order) and waits for it.
    let session = panto_bus::BusOptions {
        wait_for_router: true,
        ..args.session.options_as(&agent_identity(&args.host))?
    };
    let connect = router_endpoints(&session)?;
    match session.insecurity()? {
        Some(why) if !args.insecure => bail!(
            "refusing to serve without mutual TLS ({why}): anyone who reaches the router could \
             launch and stop this host's nodes. Give --tls DIR (this host's folder from \
             `pantograph certs`) and a tls/ or quic/ endpoint, or --insecure on a network you trust"
        ),
        Some(why) => eprintln!(
            "pantograph agent: serving WITHOUT authentication ({why}): --insecure, anyone who reaches the router may launch and stop this host's nodes"
        ),
        None => {}
    }
    let stop = panto_runtime::signals::shutdown_flag().context("waiting on signals")?;
    let grace = Duration::try_from_secs_f64(args.grace_s)
        .map_err(|_| anyhow!("--grace-s: {} is not a duration", args.grace_s))?;
    let state_dir = match &args.state_dir {
        Some(dir) => dir.clone(),
        None => state::default_dir(&args.host).map_err(|e| anyhow!(e))?,
    };
    state::private_dir(&state_dir)
        .with_context(|| format!("--state-dir {}", state_dir.display()))?;
    let options = AgentOptions {
        host: args.host.clone(),
        programs: Programs::resolve(args.bin_dir.clone()).map_err(|e| anyhow!(e))?,
        state_dir,
        work_dir: std::env::current_dir().context("the working folder")?,
        grace,
        session: NodeSession {
            connect,
            tls: args
                .session
                .tls_dir()
                .map(|d| std::path::absolute(d).unwrap_or_else(|_| d.to_path_buf())),
            zenoh: args
                .node_zenoh
                .as_ref()
                .map(|f| std::path::absolute(f).unwrap_or_else(|_| f.clone())),
        },
    };
    options.programs.check().map_err(|e| anyhow!(e))?;
    let bus = panto_bus::Bus::open(&session).context("opening the session")?;
    let mut agent = Agent::new(options.clone());
    let mut served = agent.declare(&bus)?;
    println!(
        "pantograph agent: host {} ready on {} (state in {})",
        args.host,
        panto_protocol::keys::agent_all(&args.host),
        options.state_dir.display()
    );
    let _ = std::io::stdout().flush();
    agent.run(&mut served, &stop);
    println!("pantograph agent: host {} stopped its nodes", args.host);
    Ok(())
}

/// The router endpoints of the agent's session, which its nodes connect to as well: each a
/// network endpoint (tcp/, tls/ or quic/).
fn router_endpoints(session: &panto_bus::BusOptions) -> Result<Vec<String>> {
    let config = session.to_config()?;
    let endpoints: Vec<String> =
        serde_json::from_str(&config.get_json("connect/endpoints").unwrap_or_default())
            .unwrap_or_default();
    if endpoints.is_empty() {
        bail!("--connect: the router's endpoint, which this host's nodes connect to as well");
    }
    for ep in &endpoints {
        panto_bus::check_network_endpoint(ep).map_err(|e| anyhow!("--connect {ep}: {e}"))?;
    }
    Ok(endpoints)
}
