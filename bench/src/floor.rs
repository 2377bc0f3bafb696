//! The floor: a plain Zenoh ping-pong between two processes ([`panto_bus::pingpong`]) with the
//! payload sizes of Sensors and Command and the nodes' session settings, and its peer.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command as Process, Stdio};
use std::time::Duration;

use panto_bus::BusOptions;
use panto_model::{Config, CpuSet, RealtimeParams};
use panto_plant_sim::Plant;
use panto_protocol::{encode, Command, Header};
use panto_runtime::process::{local_endpoint, ChildGuard, LocalTransport};
use panto_runtime::realtime;
use serde::{Deserialize, Serialize};

use crate::{zenoh_runtime, BenchOptions, Floor};

/// Sizes of an encoded Sensors and an encoded Command in the middle of a run (postcard's
/// integers are variable length, so late steps and clock-drawn run numbers are longest).
pub fn payload_sizes() -> anyhow::Result<(usize, usize)> {
    let config = Config::default_config()?;
    let mut plant = Plant::from_config(&config, config.trajectory.center_m, 1)?;
    plant.set_epoch(u32::MAX);
    let command = Command {
        header: Header::new(u64::from(u32::MAX), u64::MAX).in_epoch(u32::MAX),
        current_a: [0.123_456_789, -0.987_654_321],
        estimate_seq: Some(u64::from(u32::MAX)),
    };
    plant.step(&command);
    let mut sensors = plant.sensors();
    sensors.header = command.header;
    Ok((encode(&sensors).len(), encode(&command).len()))
}

/// What `pantograph bench-peer ping` prints: one JSON line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PingReport {
    pub round_trips: u64,
    pub elapsed_s: f64,
    pub lost: u64,
    pub rtt_p50_us: f64,
    pub rtt_p99_us: f64,
    pub rtt_max_us: f64,
}

fn peer(options: &BenchOptions, args: &[String]) -> Process {
    let mut cmd = Process::new(&options.peer_program);
    cmd.arg("bench-peer")
        .args(args)
        .arg("--zenoh")
        .arg(&options.zenoh)
        .env("ZENOH_RUNTIME", zenoh_runtime())
        .stdin(Stdio::null());
    cmd
}

/// One round of the floor over `transport`: `warmup`, then round trips for `window`. With a
/// `placement`, the ping runs where it puts the plant and the pong where it puts the
/// controller (the two ends of the loop's round trip).
pub fn floor(
    options: &BenchOptions,
    warmup: Duration,
    window: Duration,
    transport: LocalTransport,
    placement: Option<&RealtimeParams>,
) -> anyhow::Result<Floor> {
    let (request_bytes, reply_bytes) = payload_sizes()?;
    let endpoint =
        local_endpoint(transport).map_err(|e| anyhow::anyhow!("no free local endpoint: {e}"))?;
    let tag = format!("p{}", std::process::id());
    let common = |role: &str, cpus: Option<CpuSet>| {
        let mut args = vec![
            role.to_string(),
            "--tag".into(),
            tag.clone(),
            "--request-bytes".into(),
            request_bytes.to_string(),
            "--reply-bytes".into(),
            reply_bytes.to_string(),
        ];
        if let Some(cpus) = cpus.filter(|c| !c.is_empty()) {
            args.extend(["--cpus".into(), cpus.to_string()]);
        }
        args
    };
    let mut pong_args = common("pong", placement.map(|p| p.controller_cpus));
    pong_args.extend(["--listen".into(), endpoint.clone()]);
    let start = |args: &[String], stdout: Stdio| {
        peer(options, args)
            .stdout(stdout)
            .spawn()
            .map(ChildGuard::new)
            .map_err(|e| anyhow::anyhow!("starting {}: {e}", options.peer_program.display()))
    };
    let mut pong = start(&pong_args, Stdio::null())?;
    let mut ping_args = common("ping", placement.map(|p| p.plant_cpus));
    ping_args.extend([
        "--connect".into(),
        endpoint,
        "--warmup".into(),
        format!("{}s", warmup.as_secs_f64()),
        "--duration".into(),
        format!("{}s", window.as_secs_f64()),
    ]);
    let mut ping = start(&ping_args, Stdio::piped())?;
    let limit = warmup + window + Duration::from_secs(30);
    let out = wait_output(&mut ping, limit)?;
    let report: PingReport = serde_json::from_str(out.trim())
        .map_err(|e| anyhow::anyhow!("the ping printed no report ({e}): {out:?}"))?;
    // The ping's last request stops the pong; it is stopped on drop if it did not.
    pong.wait_exit(Duration::from_secs(3));
    Ok(Floor {
        round_trips_per_s: if report.elapsed_s > 0.0 {
            report.round_trips as f64 / report.elapsed_s
        } else {
            0.0
        },
        rtt_p50_us: report.rtt_p50_us,
        rtt_p99_us: report.rtt_p99_us,
        rtt_max_us: report.rtt_max_us,
        round_trips: report.round_trips,
        lost: report.lost,
        request_bytes,
        reply_bytes,
        rounds: Vec::new(),
    })
}

/// Waits (bounded) for a child that prints its result on stdout, and returns what it printed.
fn wait_output(child: &mut ChildGuard, limit: Duration) -> anyhow::Result<String> {
    let status = child
        .wait_exit(limit)
        .ok_or_else(|| anyhow::anyhow!("the ping did not finish within {limit:?}"))?;
    let mut out = String::new();
    if let Some(mut stdout) = child.child().and_then(|c| c.stdout.take()) {
        stdout
            .read_to_string(&mut out)
            .map_err(|e| anyhow::anyhow!("reading the ping's report: {e}"))?;
    }
    if !status.success() {
        return Err(anyhow::anyhow!("the ping failed ({status})"));
    }
    Ok(out)
}

/// `pantograph bench-peer`: one end of the floor's ping-pong.
#[derive(Debug, Clone)]
pub struct PeerOptions {
    pub ping: bool,
    pub tag: String,
    pub zenoh: Option<PathBuf>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub request_bytes: usize,
    pub reply_bytes: usize,
    pub warmup: Duration,
    pub duration: Duration,
    /// CPUs the peer's threads are pinned to before its session opens; empty: any.
    pub cpus: Vec<u16>,
}

/// Runs one end; the ping returns its report.
pub fn run_peer(
    options: &PeerOptions,
    shutdown: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Option<PingReport>> {
    if !options.cpus.is_empty() {
        // Before the session opens, so that zenoh's threads are pinned too (as a node's).
        let applied = realtime::apply(&realtime::RealtimeRequest::new(
            0,
            false,
            options.cpus.clone(),
        ));
        if !applied.refused.is_empty() {
            return Err(anyhow::anyhow!(
                "pinning the peer: {}",
                applied.refused.join("; ")
            ));
        }
    }
    let bus = panto_bus::Bus::open(&BusOptions {
        config_file: options.zenoh.clone(),
        listen: options.listen.clone(),
        connect: options.connect.clone(),
        ..Default::default()
    })?;
    if !options.ping {
        panto_bus::pingpong::pong(&bus, &options.tag, options.reply_bytes, shutdown)?;
        return Ok(None);
    }
    let trips = panto_bus::pingpong::ping(
        &bus,
        &panto_bus::pingpong::PingOptions {
            tag: options.tag.clone(),
            request_bytes: options.request_bytes,
            reply_bytes: options.reply_bytes,
            warmup: options.warmup,
            duration: options.duration,
            connect_timeout: Duration::from_secs(20),
        },
    )?;
    let (p50, p99, max) = trips.rtt.percentiles();
    Ok(Some(PingReport {
        round_trips: trips.count,
        elapsed_s: trips.elapsed.as_secs_f64(),
        lost: trips.lost,
        rtt_p50_us: p50,
        rtt_p99_us: p99,
        rtt_max_us: max,
    }))
}
