//! Plumbing every node binary shares: command-line flags, shutdown on SIGINT/SIGTERM, and the
//! small meters behind the stats queryables.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::BusOptions;

/// How the loop advances time (DESIGN.md "Time").
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stepping {
    /// The plant owns simulated time: Sensors(k) → Command(k) → step. Deterministic.
    Lockstep,
    /// Wall-clock deadlines, zero-order hold of the latest command.
    Realtime,
}

impl Stepping {
    pub fn name(self) -> &'static str {
        match self {
            Stepping::Lockstep => "lockstep",
            Stepping::Realtime => "realtime",
        }
    }
}

/// Flags common to plant-sim, controller and observer.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Robot and control configuration (TOML); default: the embedded deploy/robot.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Zenoh configuration (JSON5); --connect/--listen override its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Robot id: keys are panto/<robot>/...
    #[arg(long, default_value = "r0")]
    pub robot: String,
    /// Stepping mode.
    #[arg(long, value_enum, default_value_t = Stepping::Lockstep)]
    pub stepping: Stepping,
    /// Receive SIGTERM when the parent process dies (set by `pantograph up`/`demo`).
    #[arg(long, hide = true)]
    pub exit_with_parent: bool,
    /// Fault tests only: drop and reorder received samples, e.g.
    /// `drop=0.02,reorder=0.02,seed=7,keys=estimate` (logged as a warning at start).
    #[arg(long, value_name = "SPEC")]
    pub inject_faults: Option<crate::inject::Faults>,
}

impl NodeArgs {
    pub fn bus_options(&self) -> BusOptions {
        BusOptions {
            config_file: self.zenoh.clone(),
            mode: None,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            faults: self.inject_faults.clone(),
        }
    }
}

/// Logs to stderr: `RUST_LOG` if set, else warnings of the stack and errors of zenoh, without
/// zenoh's reports of refused duplicate connections, which a full mesh of peers produces by
/// design when two peers dial each other at once.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "warn,zenoh=error,zenoh_transport::unicast::establishment=off",
        )
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// A flag raised by SIGINT or SIGTERM.
pub fn shutdown_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&flag))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&flag))?;
    Ok(flag)
}

/// Asks the kernel for SIGTERM when the parent dies, so that a launcher killed with SIGKILL
/// leaves no node behind; raises `flag` at once if the parent is already gone.
pub fn exit_with_parent(flag: &AtomicBool) -> std::io::Result<()> {
    let parent = nix::unistd::getppid();
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .map_err(std::io::Error::from)?;
    if parent.as_raw() == 1 {
        flag.store(true, Ordering::Relaxed);
    }
    Ok(())
}

/// Why a node could not start its session.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Bus(#[from] crate::BusError),
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
}

/// Opens the node's session, then installs the shutdown flag (and `--exit-with-parent`).
/// The handlers come after the session on purpose: a client still waiting for its router
/// (the deploy configs retry forever) dies of SIGTERM like any program.
pub fn open_session(args: &NodeArgs) -> Result<(crate::Bus, Arc<AtomicBool>), StartError> {
    let bus = crate::Bus::open(&args.bus_options())?;
    let shutdown = shutdown_flag().map_err(|source| StartError::Io {
        what: "installing signal handlers",
        source,
    })?;
    if args.exit_with_parent {
        exit_with_parent(&shutdown).map_err(|source| StartError::Io {
            what: "--exit-with-parent",
            source,
        })?;
    }
    Ok((bus, shutdown))
}

/// The fault injector's counts (`injected_dropped`, `injected_late`), when one runs.
pub fn injected_counters(streams: &[Option<(u64, u64)>]) -> Vec<(String, u64)> {
    if streams.iter().all(Option::is_none) {
        return Vec::new();
    }
    let (dropped, late) = streams
        .iter()
        .flatten()
        .fold((0, 0), |(d, l), (dd, ll)| (d + dd, l + ll));
    vec![
        ("injected_dropped".into(), dropped),
        ("injected_late".into(), late),
    ]
}

/// A run number (epoch) drawn from the clock, never 0: a restarted plant or a new reset is
/// told from the run before it.
pub fn fresh_epoch() -> u32 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.subsec_nanos().wrapping_add(d.as_secs() as u32) | 1)
}

pub fn is_set(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}

/// The last N latency samples, for percentiles on demand (allocation only at creation).
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    samples_us: Vec<f64>,
    next: usize,
    filled: bool,
}

impl LatencyWindow {
    pub fn new(capacity: usize) -> Self {
        LatencyWindow {
            samples_us: vec![0.0; capacity.max(1)],
            next: 0,
            filled: false,
        }
    }

    pub fn push(&mut self, d: Duration) {
        self.push_us(d.as_secs_f64() * 1e6);
    }

    pub fn push_us(&mut self, us: f64) {
        self.samples_us[self.next] = us;
        self.next += 1;
        if self.next == self.samples_us.len() {
            self.next = 0;
            self.filled = true;
        }
    }

    pub fn clear(&mut self) {
        self.next = 0;
        self.filled = false;
    }

    /// (p50, p99, max) in µs of the samples held; zeros when empty.
    pub fn percentiles(&self) -> (f64, f64, f64) {
        let n = if self.filled {
            self.samples_us.len()
        } else {
            self.next
        };
        if n == 0 {
            return (0.0, 0.0, 0.0);
        }
        let mut v = self.samples_us[..n].to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        (rank(0.5), rank(0.99), v[n - 1])
    }
}

/// Steps per second over the last full second.
#[derive(Debug, Clone)]
pub struct RateMeter {
    started: Instant,
    window_start: Instant,
    window_steps: u64,
    rate_hz: f64,
}

impl RateMeter {
    pub fn new() -> Self {
        let now = Instant::now();
        RateMeter {
            started: now,
            window_start: now,
            window_steps: 0,
            rate_hz: 0.0,
        }
    }

    pub fn tick(&mut self) {
        self.window_steps += 1;
        let elapsed = self.window_start.elapsed();
        if elapsed >= Duration::from_secs(1) {
            self.rate_hz = self.window_steps as f64 / elapsed.as_secs_f64();
            self.window_start = Instant::now();
            self.window_steps = 0;
        }
    }

    /// The last full window's rate, or the current partial one if none is complete.
    pub fn rate_hz(&self) -> f64 {
        if self.rate_hz > 0.0 {
            self.rate_hz
        } else {
            let t = self.window_start.elapsed().as_secs_f64();
            if t > 0.0 {
                self.window_steps as f64 / t
            } else {
                0.0
            }
        }
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

impl Default for RateMeter {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles() {
        let mut w = LatencyWindow::new(100);
        assert_eq!(w.percentiles(), (0.0, 0.0, 0.0));
        for i in 1..=200u64 {
            w.push(Duration::from_micros(i));
        }
        // Holds the last 100: 101..=200 µs.
        let (p50, p99, max) = w.percentiles();
        assert!(
            (p50 - 150.0).abs() < 1e-6 && (p99 - 199.0).abs() < 1e-6 && (max - 200.0).abs() < 1e-6,
            "{p50} {p99} {max}"
        );
    }
}
