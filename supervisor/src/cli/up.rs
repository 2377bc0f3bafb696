//! `pantograph up`: start plant-sim, observer and controller here and keep them running, or
//! this host's nodes of a launch manifest.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use panto_protocol::Stepping;
use panto_runtime::args::NodeCommand;
use panto_supervisor::launcher::{free_endpoint, NodeSet, Programs};
use panto_supervisor::manifest::Loaded;
use panto_supervisor::probe;
use panto_supervisor::supervise::{Ended, Supervisor};

use panto_model::units::parse_time_s;
use panto_protocol::Node;

use super::{
    load_config_file, load_manifest, parse_case, start_nodes, CaseArg, External, LaunchArgs,
};

/// How long a node gets to stop after SIGTERM before it is killed.
const GRACE: Duration = Duration::from_secs(3);

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    launch: LaunchArgs,
    /// Endpoint where outside Zenoh clients (and the other subcommands) connect; default a
    /// free loopback port, printed at start.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    /// lockstep (deterministic, simulated time) or realtime (wall-clock deadlines).
    #[arg(long, default_value_t = Stepping::Lockstep)]
    stepping: Stepping,
    /// Initial case of the controller.
    #[arg(long, default_value = "task-dob", value_parser = parse_case)]
    case: CaseArg,
    /// Seed of the plant's PSD noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Launch manifest (deploy/*.toml): start the nodes it assigns to --host instead.
    #[arg(long, value_name = "FILE")]
    manifest: Option<PathBuf>,
    /// Which host of the manifest this machine is.
    #[arg(long, requires = "manifest")]
    host: Option<String>,
    /// Validate the manifest (one line per problem) and start nothing.
    #[arg(long, requires = "manifest")]
    check: bool,
    /// Realtime: start even when the probe says this machine cannot hold the rate.
    #[arg(long)]
    force: bool,
    /// A role someone else runs (plant, observer or controller; repeatable): not started here,
    /// waited for under the readiness contract once it connects to the --listen endpoint.
    #[arg(long, value_name = "ROLE", conflicts_with = "manifest")]
    external: Vec<Node>,
    /// How long to wait for the external roles to be ready, e.g. 2min.
    #[arg(long, value_name = "TIME", default_value = "120s", value_parser = parse_time_s)]
    external_wait: f64,
    /// The zenoh router's program, for manifests whose host runs zenohd.
    #[arg(long, value_name = "PROGRAM", default_value = "zenohd")]
    zenohd: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if let Some(path) = &args.manifest {
        return up_manifest(&args, path);
    }
    let config = load_config_file(args.launch.config.as_deref())?;
    if args.stepping == Stepping::Realtime {
        check_realtime_rate(config.control.rate_hz, args.force)?;
    }
    let hub = match args.listen {
        Some(ep) => ep,
        None => free_endpoint().context("--listen: no free loopback port")?,
    };
    let mut supervisor = Supervisor::new().context("waiting on signals")?;
    let external = if args.external.is_empty() {
        External::default()
    } else {
        External {
            nodes: args.external.clone(),
            wait: Duration::from_secs_f64(args.external_wait),
        }
    };
    let (client, mut nodes) = start_nodes(
        &args.launch,
        &hub,
        args.stepping,
        NodeCommand {
            seed: Some(args.seed),
            ..NodeCommand::default()
        }
        .args(),
        NodeCommand {
            case: Some(args.case.0.name().into()),
            ..NodeCommand::default()
        }
        .args(),
        &external,
    )?;
    println!(
        "pantograph up: robot {} ({}), listening on {hub}",
        client.robot, args.stepping
    );
    for (name, pid) in nodes.pids() {
        println!("  {name:<10} pid {pid}");
    }
    for node in &external.nodes {
        println!("  {:<10} external", node.name());
    }
    println!("connect with: pantograph status --connect {hub}   (Ctrl-C stops everything)");
    let _ = std::io::stdout().flush();
    keep_running(&mut supervisor, &mut nodes, "")
}

/// Realtime: probes the timer and the bus (a look is a quarter second of each; while the pooled
/// looks refuse, up to four of them, two seconds in all) and refuses a rate this machine cannot
/// hold, unless forced.
fn check_realtime_rate(rate_hz: f64, force: bool) -> Result<()> {
    let probe = probe::measure(rate_hz).map_err(|e| anyhow!("realtime probe: {e}"))?;
    match probe.check(rate_hz) {
        Ok(()) => {
            eprintln!("pantograph up: realtime probe: {}", probe.summary());
            Ok(())
        }
        Err(refused) if force => {
            eprintln!("pantograph up: warning (--force): {refused}");
            Ok(())
        }
        Err(refused) => Err(refused.into()),
    }
}

/// Supervises until Ctrl-C/SIGTERM or until a node exits (an error naming it).
fn keep_running(supervisor: &mut Supervisor, nodes: &mut NodeSet, which: &str) -> Result<()> {
    let outcome = supervisor.run(nodes, GRACE);
    if !outcome.killed.is_empty() {
        eprintln!("pantograph up: had to kill {}", outcome.killed.join(", "));
    }
    match outcome.ended {
        Ended::Stopped => Ok(()),
        Ended::Exited(exited) => bail!("{exited}; stopped the other nodes{which}"),
    }
}

/// `up --manifest`: checks the manifest, or starts the nodes it assigns to `--host` and keeps
/// them running until SIGINT/SIGTERM (or until one exits).
fn up_manifest(args: &Args, path: &Path) -> Result<()> {
    if args.check {
        let loaded = load_manifest(path)?;
        println!("{}: ok", path.display());
        for (name, host) in &loaded.manifest.hosts {
            let nodes = if host.nodes.is_empty() {
                "no nodes (supervisor)".to_string()
            } else {
                let names: Vec<&str> = host.nodes.iter().map(|p| p.name()).collect();
                names.join(", ")
            };
            println!("  {name:<12} {nodes}");
        }
        for node in &loaded.manifest.external {
            println!("  {:<12} {node} (external: started by its owner)", "-");
        }
        return Ok(());
    }
    let loaded = Loaded::read(path).map_err(|e| anyhow!(e))?;
    let Some(host) = &args.host else {
        bail!("--host: which host of {} is this machine?", path.display());
    };
    let mut supervisor = Supervisor::new().context("waiting on signals")?;
    let programs = Programs::resolve(args.launch.bin_dir.clone()).map_err(|e| anyhow!(e))?;
    let mut nodes =
        NodeSet::launch_manifest(&loaded, host, &programs, &args.zenohd).map_err(|e| anyhow!(e))?;
    let m = &loaded.manifest;
    if nodes.pids().is_empty() {
        println!(
            "pantograph up: host {host} of {} runs no nodes",
            path.display()
        );
        return Ok(());
    }
    println!(
        "pantograph up: robot {} ({}), host {host} of {}",
        m.robot,
        m.stepping,
        path.display()
    );
    for (name, pid) in nodes.pids() {
        println!("  {name:<10} pid {pid}");
    }
    let _ = std::io::stdout().flush();
    keep_running(&mut supervisor, &mut nodes, &format!(" of host {host}"))
}
