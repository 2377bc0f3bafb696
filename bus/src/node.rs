//! Plumbing every node binary shares: command-line flags, shutdown on SIGINT/SIGTERM, and the
//! small meters behind the stats queryables.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use crate::{BusError, BusOptions};

pub use panto_protocol::Stepping;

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
    /// Session mode: peer (on one machine, the nodes' full mesh) or client (of a router across
    /// machines: waits for it at start and reconnects when it restarts). Default: the Zenoh
    /// file's, else peer.
    #[arg(long, value_name = "MODE", value_parser = ["peer", "client"])]
    pub mode: Option<String>,
    /// Mutual TLS with the certificates of this folder (as `pantograph certs` writes one per
    /// host): ca.pem, and the identity's .pem and .key.
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// The identity of --tls to present (default: <robot>-<program>, e.g. r0-plant-sim).
    #[arg(long, value_name = "NAME", requires = "tls")]
    pub identity: Option<String>,
    /// Robot id: keys are panto/<robot>/...
    #[arg(long, default_value = "r0")]
    pub robot: String,
    /// Stepping mode: lockstep or realtime.
    #[arg(long, default_value_t = Stepping::Lockstep)]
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
    /// The session of `program` (plant-sim, observer, controller) with these flags.
    pub fn bus_options(&self, program: &str) -> BusOptions {
        let client = self.mode.as_deref() == Some("client");
        BusOptions {
            config_file: self.zenoh.clone(),
            mode: self.mode.clone(),
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            faults: self.inject_faults.clone(),
            wait_for_router: client,
            tls: self.tls.as_ref().map(|dir| crate::TlsIdentity {
                dir: dir.clone(),
                name: self
                    .identity
                    .clone()
                    .unwrap_or_else(|| node_identity(&self.robot, program)),
            }),
        }
    }
}

/// The identity a node presents on a secured deployment: `<robot>-<program>`, e.g.
/// `r0-plant-sim` (the certificate's common name, which the router's access control grants
/// that node's rights to, on that robot's keys only).
pub fn node_identity(robot: &str, program: &str) -> String {
    format!("{robot}-{program}")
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

/// What every node program does around its loop: checks the robot id, `prepare`s (loads the
/// configuration), opens the session from the flags, runs `node` until SIGINT/SIGTERM and closes
/// the session. Any error is one line `<program>: error: …` on stderr and exit code 1.
pub fn run_program<C, E: std::fmt::Display>(
    program: &str,
    args: &NodeArgs,
    prepare: impl FnOnce() -> Result<C, E>,
    node: impl FnOnce(&crate::Bus, C, &AtomicBool) -> Result<(), E>,
) -> std::process::ExitCode {
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("{program}: error: {e:#}");
        std::process::ExitCode::FAILURE
    };
    if let Err(e) = panto_protocol::keys::validate_robot_id(&args.robot) {
        return fail(&e);
    }
    let prepared = match prepare() {
        Ok(prepared) => prepared,
        Err(e) => return fail(&e),
    };
    let (bus, shutdown) = match open_session(program, args) {
        Ok(opened) => opened,
        Err(e) => return fail(&e),
    };
    if let Err(e) = node(&bus, prepared, &shutdown) {
        return fail(&e);
    }
    match bus.close() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => fail(&e),
    }
}

/// Opens the node's session, then installs the shutdown flag (and `--exit-with-parent`).
/// The handlers come after the session on purpose: a client still waiting for its router
/// (the deploy configs retry forever) dies of SIGTERM like any program.
pub fn open_session(
    program: &str,
    args: &NodeArgs,
) -> Result<(crate::Bus, Arc<AtomicBool>), StartError> {
    let bus = crate::Bus::open(&args.bus_options(program))?;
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

/// The fault injector's counts over a node's received streams, when one runs.
pub fn injected_counters(streams: &[Option<(u64, u64)>]) -> Option<panto_protocol::Injected> {
    if streams.iter().all(Option::is_none) {
        return None;
    }
    let (dropped, late) = streams
        .iter()
        .flatten()
        .fold((0, 0), |(d, l), (dd, ll)| (d + dd, l + ll));
    Some(panto_protocol::Injected { dropped, late })
}

/// A run number (epoch) drawn from the clock, never 0: a restarted plant or a new reset is
/// told from the run before it.
pub fn fresh_epoch() -> u32 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.subsec_nanos().wrapping_add(d.as_secs() as u32) | 1)
}

/// A node's state, shared by the zenoh receive callbacks that step it
/// ([`crate::Bus::subscribe_inline`]) and the node's own thread (requests, timeouts). A step
/// that fails on a receive thread leaves its error here for the node's thread to return.
pub struct Shared<N> {
    state: Arc<Mutex<N>>,
    failure: Arc<Mutex<Option<BusError>>>,
}

impl<N: Send + 'static> Shared<N> {
    pub fn new(state: N) -> Self {
        Shared {
            state: Arc::new(Mutex::new(state)),
            failure: Arc::new(Mutex::new(None)),
        }
    }

    /// The state (after a panic elsewhere, as that left it).
    pub fn lock(&self) -> MutexGuard<'_, N> {
        lock(&self.state)
    }

    /// A callback for [`crate::Bus::subscribe_inline`] that runs `step` under the lock; the
    /// first error it returns is kept for [`Self::take_failure`].
    pub fn step_with<M: 'static>(
        &self,
        step: fn(&mut N, M) -> Result<(), BusError>,
    ) -> impl Fn(M) + Send + Sync + 'static {
        let (state, failure) = (Arc::clone(&self.state), Arc::clone(&self.failure));
        move |message| {
            let outcome = step(&mut lock(&state), message);
            if let Err(e) = outcome {
                lock(&failure).get_or_insert(e);
            }
        }
    }

    /// Why a step on a receive thread failed, if one did.
    pub fn take_failure(&self) -> Option<BusError> {
        lock(&self.failure).take()
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

pub fn is_set(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}

/// Latencies since creation or the last [`Self::clear`], as a log-linear histogram: 32 bins
/// per octave (percentiles within 3 %), exact below 32 ns, up to 2⁴⁰ ns (18 minutes), plus
/// the exact maximum. A push is a few integer operations, no allocation and no sort, so the
/// per-step path never pays for a percentile, and a stats request never sorts in the loop.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    bins: Box<[u64; HISTOGRAM_BINS]>,
    count: u64,
    max_ns: u64,
}

const SUB_BITS: u32 = 5;
const SUB: u64 = 1 << SUB_BITS;
const TOP_OCTAVE: u32 = 40;
const HISTOGRAM_BINS: usize = ((TOP_OCTAVE + 1 - SUB_BITS + 1) as usize) * SUB as usize;

impl LatencyHistogram {
    pub fn new() -> Self {
        LatencyHistogram {
            bins: Box::new([0; HISTOGRAM_BINS]),
            count: 0,
            max_ns: 0,
        }
    }

    pub fn push(&mut self, d: Duration) {
        self.push_ns(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    /// A latency in µs; negative and non-finite values count as zero.
    pub fn push_us(&mut self, us: f64) {
        let ns = if us.is_finite() && us > 0.0 {
            (us * 1e3).round() as u64
        } else {
            0
        };
        self.push_ns(ns);
    }

    pub fn push_ns(&mut self, ns: u64) {
        let ns = ns.min((1 << (TOP_OCTAVE + 1)) - 1);
        self.bins[bin_of(ns)] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Adds `other`'s latencies to these, as if each had been pushed here.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (mine, theirs) in self.bins.iter_mut().zip(other.bins.iter()) {
            *mine += theirs;
        }
        self.count += other.count;
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    pub fn clear(&mut self) {
        self.bins.fill(0);
        self.count = 0;
        self.max_ns = 0;
    }

    /// The value at quantile `p` (0..=1) in µs: the middle of its bin (never above the
    /// maximum seen); 0 when empty.
    pub fn quantile_us(&self, p: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((p.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                let (low, width) = bin_range(i);
                return (low as f64 + 0.5 * (width - 1) as f64).min(self.max_ns as f64) / 1e3;
            }
        }
        self.max_ns as f64 / 1e3
    }

    /// (p50, p99, max) in µs; zeros when empty.
    pub fn percentiles(&self) -> (f64, f64, f64) {
        (
            self.quantile_us(0.5),
            self.quantile_us(0.99),
            self.max_ns as f64 / 1e3,
        )
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Bin of a value below 2^(TOP_OCTAVE + 1): exact below `SUB`, then `SUB` bins per octave.
fn bin_of(ns: u64) -> usize {
    if ns < SUB {
        return ns as usize;
    }
    let octave = 63 - ns.leading_zeros();
    let sub = (ns >> (octave - SUB_BITS)) & (SUB - 1);
    ((octave - SUB_BITS + 1) as u64 * SUB + sub) as usize
}

/// (lowest value, width) of bin `i`.
fn bin_range(i: usize) -> (u64, u64) {
    let i = i as u64;
    if i < SUB {
        return (i, 1);
    }
    let octave = (i / SUB) as u32 + SUB_BITS - 1;
    let sub = i % SUB;
    let width = 1u64 << (octave - SUB_BITS);
    ((1u64 << octave) + sub * width, width)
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
    fn histogram_percentiles_are_within_three_percent() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.percentiles(), (0.0, 0.0, 0.0));
        for i in 1..=10_000u64 {
            h.push(Duration::from_micros(i));
        }
        let (p50, p99, max) = h.percentiles();
        assert!((p50 - 5000.0).abs() < 0.03 * 5000.0, "p50 {p50}");
        assert!((p99 - 9900.0).abs() < 0.03 * 9900.0, "p99 {p99}");
        assert_eq!(max, 10_000.0);
        assert_eq!(h.count(), 10_000);
        h.clear();
        assert_eq!(h.percentiles(), (0.0, 0.0, 0.0));
        // Small values are exact; huge and invalid ones are clamped, never a panic.
        h.push_ns(7);
        assert_eq!(h.quantile_us(1.0), 0.007);
        h.push_us(f64::NAN);
        h.push_us(-3.0);
        h.push(Duration::from_secs(1 << 20));
        assert_eq!(h.count(), 4);
        assert!(h.quantile_us(1.0) > 1e9);
    }

    #[test]
    fn merged_histograms_are_one_histogram_of_both() {
        let mut odd = LatencyHistogram::new();
        let mut even = LatencyHistogram::new();
        let mut all = LatencyHistogram::new();
        for i in 1..=2_000u64 {
            let h = if i % 2 == 1 { &mut odd } else { &mut even };
            h.push(Duration::from_micros(i));
            all.push(Duration::from_micros(i));
        }
        odd.merge(&even);
        assert_eq!(odd.count(), all.count());
        assert_eq!(odd.percentiles(), all.percentiles());
        assert_eq!(odd.quantile_us(0.9), all.quantile_us(0.9));
    }

    #[test]
    fn every_value_falls_in_its_own_bin() {
        for ns in (0..100_000u64).chain([1 << 20, (1 << 41) - 1]) {
            let (low, width) = bin_range(bin_of(ns));
            assert!(
                low <= ns && ns < low + width,
                "{ns}: [{low}, {})",
                low + width
            );
            assert!(bin_of(ns) < HISTOGRAM_BINS);
        }
    }
}
