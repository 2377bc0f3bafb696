//! The benchmark behind `pantograph bench`: the loop's speed, measured in one run against
//! Zenoh's own round trip.
//!
//! 1. **Floor**: a plain Zenoh ping-pong between two processes ([`panto_bus::pingpong`]) with
//!    the payload sizes of Sensors and Command and the nodes' session settings (the same
//!    Zenoh configuration file, QoS and `ZENOH_RUNTIME`).
//! 2. **Lockstep** across processes (plant-sim, observer, controller; d = 1 and d = 0): steps
//!    per second, and its ratio to the floor's round trips per second. Floor and lockstep
//!    alternate in rounds (5, or 2 with `--quick`) and the medians are reported. Each round
//!    also runs the floor and lockstep d = 1 with the nodes on Unix domain sockets, and on
//!    both transports with the nodes placed on CPUs ([`placement`]) and the floor's two ends
//!    pinned where the plant and the controller run.
//! 3. **Realtime** at 1 kHz, then at higher rates until one is not sustained: overrun
//!    fraction, command latency (plant publishes Sensors(k) → Command(k) arrives at the
//!    plant), and the age of the estimate the controller used.
//! 4. **In-process** closed loop, each of the paper's four cases, on one thread; and the
//!    instructions per closed-loop step under callgrind (when valgrind is installed), the
//!    shipped truth integration beside its textbook form.
//! 5. **Scale**: 1, 2, 4, 8 robots (one plant, observer and controller each) on one bus, in
//!    lockstep: aggregate and per-robot steps per second.
//!
//! Every part measures a window after a warm-up, from the nodes' own counters (stats
//! queries), so the supervisor adds no subscriber, and no traffic, to the loop it measures.
//!
//! The nodes are started by whoever runs the bench, through [`Deploy`] (the supervisor's
//! launcher in `pantograph bench`): this crate measures, it starts no process itself.
//!
//! # Layout
//! - this file: the options, the report's types and [`run`], which sequences the parts;
//! - [`floor`]: the ping-pong floor and its peer (`pantograph bench-peer`);
//! - [`rounds`]: floor and lockstep in rounds on each one-host setup, and the scale part;
//! - [`realtime`]: the realtime configuration and the rate ladder;
//! - [`local`]: what needs no bus: the in-process loop and the bare timer loop;
//! - [`table`]: the table for people.

use std::path::PathBuf;
use std::time::Duration;

use panto_controller::{Case, Circle};
use panto_model::Config;
use panto_protocol::{Node, NodeStats, Stepping};
use serde::{Deserialize, Serialize};

pub mod floor;
pub mod instructions;
pub mod local;
pub mod realtime;
pub mod rounds;
pub mod table;

pub use floor::{payload_sizes, run_peer, PeerOptions, PingReport};
pub use instructions::{instructions, Instructions};
pub use local::{in_process, timer_floor};
pub use panto_runtime::process::LocalTransport;
pub use realtime::{realtime_config, realtime_options, LADDER_HZ, MAX_OVERRUN_FRACTION};
pub use rounds::{describe_placement, long_circle, placement};
pub use table::table;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// A few seconds per part instead of the full windows.
    pub quick: bool,
    /// The program started twice as the floor's ping and pong (`pantograph bench-peer`).
    pub peer_program: PathBuf,
    /// Zenoh configuration (JSON5) of every session: floor, nodes and the supervisor.
    pub zenoh: PathBuf,
    /// What `zenoh` is, for the report (e.g. "loopback TCP, low-latency transport").
    pub transport: String,
    /// Robot counts of the scale part.
    pub scale: Vec<usize>,
}

/// How long each part runs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Windows {
    /// Rounds of floor and lockstep.
    pub(crate) rounds: usize,
    pub(crate) warmup: Duration,
    pub(crate) floor: Duration,
    pub(crate) lockstep: Duration,
    pub(crate) realtime_1khz: Duration,
    pub(crate) realtime_ladder: Duration,
    pub(crate) in_process: Duration,
    pub(crate) scale: Duration,
}

impl Windows {
    pub(crate) fn of(quick: bool) -> Windows {
        let s = Duration::from_secs_f64;
        if quick {
            // A smoke run: every part runs and reports, in windows long enough for a rate
            // (hundreds of steps) and short enough for the test suite.
            Windows {
                rounds: 2,
                warmup: s(0.2),
                floor: s(0.5),
                lockstep: s(0.5),
                realtime_1khz: s(1.0),
                realtime_ladder: s(0.5),
                in_process: s(0.25),
                scale: s(1.0),
            }
        } else {
            Windows {
                rounds: 5,
                warmup: s(1.0),
                floor: s(3.0),
                lockstep: s(3.0),
                realtime_1khz: s(30.0),
                realtime_ladder: s(5.0),
                in_process: s(3.0),
                scale: s(8.0),
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub os: String,
    pub transport: String,
    pub zenoh_runtime: String,
    pub quick: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Floor {
    pub round_trips_per_s: f64,
    pub rtt_p50_us: f64,
    pub rtt_p99_us: f64,
    pub rtt_max_us: f64,
    pub round_trips: u64,
    pub lost: u64,
    /// Request and reply sizes: an encoded Sensors and an encoded Command.
    pub request_bytes: usize,
    pub reply_bytes: usize,
    /// Round trips per second of each round (`round_trips_per_s` is their median; the
    /// percentiles are those of the round closest to it).
    pub rounds: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lockstep {
    pub d: u32,
    /// Median of the rounds.
    pub steps_per_s: f64,
    /// Median over the rounds of steps per second over the same round's floor.
    pub ratio_to_floor: f64,
    /// Steps per second of each round.
    pub rounds: Vec<f64>,
    /// Steps the controller took without Estimate(k − d) (0 when the observer kept up).
    pub estimates_missing: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Realtime {
    pub rate_hz: f64,
    pub seconds: f64,
    pub steps: u64,
    /// Ticks lost (a step more than a whole period late) per step.
    pub overrun_fraction: f64,
    /// Sensors(k) published → Command(k) received, at the plant.
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    /// Steps between the sensor sample a command answers and the one the estimate it used
    /// came from, in µs.
    pub estimate_age_p50_us: f64,
    pub estimate_age_p99_us: f64,
    pub watchdog_trips: u64,
    /// Fewer than 0.1 % overruns and no watchdog trip.
    pub sustained: bool,
    /// The machine's own floor: the overrun fraction of a bare loop that only sleeps to the
    /// same deadlines (same rule), measured just before, for as long.
    pub timer_overrun_fraction: f64,
    /// The real-time options the plant ran with (`[realtime]`; the default: none asked).
    #[serde(default)]
    pub options: panto_protocol::RealtimeApplied,
}

/// Floor and lockstep d = 1 with the nodes on one local transport, in the same rounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OneHost {
    /// `tcp` (loopback) or `unix` (Unix domain sockets).
    pub transport: String,
    /// Where the nodes ran, and the floor's ping and pong with the plant and the controller
    /// (see [`placement`]); None: wherever the scheduler put them.
    #[serde(default)]
    pub placement: Option<String>,
    /// Medians of the rounds.
    pub floor_round_trips_per_s: f64,
    pub lockstep_steps_per_s: f64,
    /// Median over the rounds of lockstep over the same round's floor on this transport.
    pub ratio_to_floor: f64,
    /// Lockstep over TCP's lockstep, median over the rounds.
    pub ratio_to_tcp: f64,
    pub floor_rounds: Vec<f64>,
    pub lockstep_rounds: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InProcess {
    pub case: String,
    /// The whole loop: plant simulation (4 RK4 sub-steps: 16 model evaluations), observer,
    /// controller.
    pub steps_per_s: f64,
    /// Observer and controller only, on the same loop's sensor samples.
    pub control_steps_per_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scale {
    pub robots: usize,
    pub aggregate_steps_per_s: f64,
    pub per_robot_steps_per_s: Vec<f64>,
    /// Aggregate over the one-robot aggregate of this run (None when 1 is not in `--scale`).
    pub speedup: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub machine: Machine,
    pub floor: Floor,
    pub lockstep: Vec<Lockstep>,
    pub realtime: Vec<Realtime>,
    /// The highest rate of `realtime` that was sustained (None: not even 1 kHz).
    pub highest_sustained_hz: Option<f64>,
    pub in_process: Vec<InProcess>,
    /// Instructions per closed-loop step (None: valgrind not installed, or `--quick`).
    #[serde(default)]
    pub instructions: Option<Instructions>,
    /// Lockstep d = 1 on each local transport.
    #[serde(default)]
    pub one_host: Vec<OneHost>,
    pub scale: Vec<Scale>,
}

/// Robots on one bus, each a plant, an observer and a controller, started for the bench.
pub trait Deployment {
    /// How many robots.
    fn robots(&self) -> usize;
    /// Starts `circle` on every robot (task-dob, from a reset).
    fn start(&self, circle: Circle) -> anyhow::Result<()>;
    /// Stops every robot: in lockstep the loop then waits, idle.
    fn stop(&self) -> anyhow::Result<()>;
    /// The stats of `node` of robot `robot` (0-based).
    fn stats(&self, robot: usize, node: Node) -> anyhow::Result<NodeStats>;
}

/// Starts deployments: `robots` robots on one bus with `config`, stepped as `stepping`.
pub trait Deploy {
    /// The nodes reach each other over `transport` (the supervisor's hub stays on TCP).
    fn deploy(
        &self,
        config: &Config,
        stepping: Stepping,
        robots: usize,
        transport: LocalTransport,
    ) -> anyhow::Result<Box<dyn Deployment>>;
}

/// Runs every part; `progress` gets one line per part as it starts.
pub fn run(
    options: &BenchOptions,
    deployer: &dyn Deploy,
    progress: &dyn Fn(&str),
) -> anyhow::Result<BenchReport> {
    let w = Windows::of(options.quick);
    let (floor, lockstep, one_host) = rounds::in_rounds(options, deployer, progress, &w)?;
    let (realtime, highest_sustained_hz) = realtime::ladder(deployer, progress, &w)?;
    progress("in-process closed loop, one thread");
    let in_process = Case::ALL
        .into_iter()
        .map(|case| local::in_process(case, w.in_process))
        .collect::<Result<Vec<_>, _>>()?;
    let instructions = if options.quick {
        None
    } else {
        progress("instructions per closed-loop step under callgrind, shipped and textbook truth");
        instructions::instructions(&options.peer_program)?
    };
    let scale = rounds::scale(options, deployer, progress, &w)?;
    Ok(BenchReport {
        machine: machine(options),
        floor,
        lockstep,
        realtime,
        highest_sustained_hz,
        in_process,
        instructions,
        one_host,
        scale,
    })
}

fn machine(options: &BenchOptions) -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .and_then(|l| l.split_once(':'))
        .map_or("unknown".to_string(), |(_, v)| v.trim().to_string());
    let os = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|r| format!("{} {}", std::env::consts::OS, r.trim()))
        .unwrap_or_else(|_| std::env::consts::OS.to_string());
    Machine {
        cpu,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        os,
        transport: options.transport.clone(),
        zenoh_runtime: zenoh_runtime(),
        quick: options.quick,
    }
}

/// The ZENOH_RUNTIME the nodes get: the user's, else [`panto_runtime::process::SMALL_RUNTIME`].
pub fn zenoh_runtime() -> String {
    std::env::var("ZENOH_RUNTIME")
        .unwrap_or_else(|_| panto_runtime::process::SMALL_RUNTIME.to_string())
}

/// The median (the mean of the middle two for an even count); 0 when empty.
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Writes `text` as the bench's Zenoh configuration in a fresh folder; returns its path.
pub fn write_zenoh_config(text: &str) -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("pantograph-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let path = dir.join("zenoh.json5");
    std::fs::write(&path, text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(path)
}

/// Checks the options before anything starts.
pub fn check(options: &BenchOptions) -> anyhow::Result<()> {
    if options.scale.iter().any(|&n| n == 0 || n > 64) {
        anyhow::bail!("--scale: robot counts must be in 1..=64");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians() {
        assert_eq!(median(&[]), 0.0);
        assert_eq!(median(&[3.0]), 3.0);
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    }
}
