//! `pantograph bench` (the loop's speed against Zenoh's own round trip, see [`panto_bench`])
//! and `pantograph bench-peer`, one end of its ping-pong.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use panto_bench as bench;
use panto_model::units::parse_time_s;
use panto_runtime::signals::shutdown_flag;
use panto_supervisor::bench_stack::Launcher;
use panto_supervisor::launcher::Programs;

use super::LOOPBACK_LOWLATENCY;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A few seconds per part (a smoke run; the README's figures are from a full run).
    #[arg(long)]
    quick: bool,
    /// Print one JSON object (for tracking over time).
    #[arg(long)]
    json: bool,
    /// Robot counts of the scale part, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 2, 4, 8])]
    scale: Vec<usize>,
    /// Where the node binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for every session instead of the low-latency loopback one.
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let (zenoh, transport, written) = match &args.zenoh {
        Some(path) => {
            panto_bus::check_config_file(path)?;
            (
                path.clone(),
                format!("zenoh config {}", path.display()),
                false,
            )
        }
        None => (
            bench::write_zenoh_config(LOOPBACK_LOWLATENCY)?,
            "loopback TCP, zenoh low-latency transport (deploy/zenoh/loopback-lowlatency.json5)"
                .to_string(),
            true,
        ),
    };
    let options = bench::BenchOptions {
        quick: args.quick,
        peer_program: std::env::current_exe().context("locating this program")?,
        zenoh: zenoh.clone(),
        transport,
        scale: args.scale.clone(),
    };
    bench::check(&options)?;
    let launcher = Launcher {
        programs: Programs::resolve(args.bin_dir.clone()).map_err(|e| anyhow!(e))?,
        zenoh: zenoh.clone(),
    };
    launcher.programs.check().map_err(|e| anyhow!(e))?;
    let result = bench::run(&options, &launcher, &|part| eprintln!("bench: {part}"));
    if written {
        if let Some(dir) = zenoh.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
    let report = result?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", bench::table(&report));
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// ping or pong.
    #[arg(value_parser = ["ping", "pong"])]
    role: String,
    #[arg(long)]
    tag: String,
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
    #[arg(long)]
    listen: Vec<String>,
    #[arg(long)]
    connect: Vec<String>,
    #[arg(long, default_value_t = 64)]
    request_bytes: usize,
    #[arg(long, default_value_t = 64)]
    reply_bytes: usize,
    #[arg(long, default_value = "1s", value_parser = parse_time_s)]
    warmup: f64,
    #[arg(long, default_value = "10s", value_parser = parse_time_s)]
    duration: f64,
    /// CPUs to pin this peer to (every thread), comma-separated; default any.
    #[arg(long, value_delimiter = ',')]
    cpus: Vec<u16>,
}

pub fn run_peer(args: PeerArgs) -> Result<()> {
    let shutdown = shutdown_flag()?;
    let options = bench::PeerOptions {
        ping: args.role == "ping",
        tag: args.tag,
        zenoh: args.zenoh,
        listen: args.listen,
        connect: args.connect,
        request_bytes: args.request_bytes,
        reply_bytes: args.reply_bytes,
        warmup: Duration::from_secs_f64(args.warmup),
        duration: Duration::from_secs_f64(args.duration),
        cpus: args.cpus,
    };
    if let Some(report) = bench::run_peer(&options, &shutdown)? {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}
