//! `pantograph agent --host NAME`: this host's agent for `pantograph launch` (see
//! [`panto_supervisor::agent`]). It waits for the router at start, and prints its ready line
//! once a launch can reach it.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use panto_supervisor::agent::{Agent, AgentOptions};
use panto_supervisor::launcher::Programs;

use super::SessionArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    session: SessionArgs,
    /// This host's name in the manifests (`[hosts.<name>]`): the agent runs that part only.
    #[arg(long)]
    host: String,
    /// Folder where each launch's configuration files and node logs are written (default:
    /// pantograph-agent-<host> in the temporary folder).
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
    let stop = panto_bus::node::shutdown_flag().context("waiting on signals")?;
    let grace = Duration::try_from_secs_f64(args.grace_s)
        .map_err(|_| anyhow!("--grace-s: {} is not a duration", args.grace_s))?;
    let options = AgentOptions {
        host: args.host.clone(),
        programs: Programs::resolve(args.bin_dir.clone()).map_err(|e| anyhow!(e))?,
        state_dir: args.state_dir.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("pantograph-agent-{}", args.host))
        }),
        work_dir: std::env::current_dir().context("the working folder")?,
        grace,
    };
    options.programs.check().map_err(|e| anyhow!(e))?;
    // A daemon: it may start before the router (machines boot in any order) and waits for it.
    let session = panto_bus::BusOptions {
        wait_for_router: true,
        ..args.session.options()?
    };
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
