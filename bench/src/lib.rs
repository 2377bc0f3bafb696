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
//! The nodes are started by whoever runs the bench, through [`Launch`] (the supervisor's
//! launcher in `pantograph bench`): this crate measures, it does not deploy.
//!
//! # Layout
//! - this file: the options, the report's types and [`run`], which sequences the parts;
//! - [`floor`]: the ping-pong floor and its peer (`pantograph bench-peer`);
//! - [`local`]: what needs no bus: the in-process loop and the bare timer loop;
//! - [`table`]: the table for people.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use panto_controller::{Case, Circle, Controller};
use panto_model::Config;
use panto_protocol::{Node, NodeStats, Stepping};
use serde::{Deserialize, Serialize};

pub mod floor;
pub mod instructions;
pub mod local;
pub mod table;

pub use floor::{payload_sizes, run_peer, PeerOptions, PingReport};
pub use instructions::{instructions, Instructions};
pub use local::{in_process, timer_floor};
pub use panto_runtime::process::LocalTransport;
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
struct Windows {
    /// Rounds of floor and lockstep.
    rounds: usize,
    warmup: Duration,
    floor: Duration,
    lockstep: Duration,
    realtime_1khz: Duration,
    realtime_ladder: Duration,
    in_process: Duration,
    scale: Duration,
}

impl Windows {
    fn of(quick: bool) -> Windows {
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

/// Rates tried after 1 kHz.
pub const LADDER_HZ: [f64; 4] = [2000.0, 5000.0, 10_000.0, 20_000.0];
/// A realtime rate is sustained when fewer ticks than this are lost (and the watchdog never
/// trips).
pub const MAX_OVERRUN_FRACTION: f64 = 1e-3;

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

/// The `[realtime]` options of the bench's second 1 kHz run: SCHED_FIFO 50 for each loop and
/// locked memory (no CPU pinning: which CPUs to give the loops is the deployment's choice).
pub fn realtime_options() -> panto_model::RealtimeParams {
    panto_model::RealtimeParams {
        fifo_priority: 50,
        lock_memory: true,
        ..Default::default()
    }
}

/// Where the bench's placed setups run the nodes, from the CPUs this process may use: the
/// plant on the first, the controller on the second, and the observer at SCHED_IDLE on a third
/// or, with two, beside the controller (which waits while the plant integrates, when the
/// observer steps at d = 1; SCHED_IDLE lets the controller's step take the CPU from it at once).
/// None with fewer than two CPUs.
pub fn placement(cpus: &[u16]) -> Option<panto_model::RealtimeParams> {
    let cpu = |c: u16| panto_model::CpuSet::of(&[c]).ok();
    let (plant, controller) = (cpu(*cpus.first()?)?, cpu(*cpus.get(1)?)?);
    let observer = match cpus.get(2) {
        Some(&c) => cpu(c)?,
        None => controller,
    };
    Some(panto_model::RealtimeParams {
        plant_cpus: plant,
        controller_cpus: controller,
        observer_cpus: observer,
        observer_idle: true,
        ..Default::default()
    })
}

/// A placement as the report says it.
pub fn describe_placement(p: &panto_model::RealtimeParams) -> String {
    format!(
        "plant CPU {}, controller CPU {}, observer CPU {}{}",
        p.plant_cpus,
        p.controller_cpus,
        p.observer_cpus,
        if p.observer_idle {
            " at SCHED_IDLE"
        } else {
            ""
        }
    )
}

/// Checks that every node of a placed deployment got its placement (a figure of nodes the
/// system did not place would be reported as placed).
fn granted(deployment: &dyn Deployment) -> Result<(), String> {
    for node in Node::ALL {
        let realtime = deployment.stats(0, node)?.realtime;
        if !realtime.refused.is_empty() {
            return Err(format!(
                "placing the {node}: refused {}",
                realtime.refused.join("; ")
            ));
        }
    }
    Ok(())
}

/// One one-host setup and its figures, round by round.
struct Setup {
    transport: LocalTransport,
    placement: Option<panto_model::RealtimeParams>,
    floors: Vec<f64>,
    rates: Vec<f64>,
}

impl Setup {
    fn name(&self) -> String {
        match self.placement {
            None => format!("on {}", self.transport.name()),
            Some(_) => format!("on {}, placed", self.transport.name()),
        }
    }

    /// Medians of the rounds, ratios against its own floor and TCP's lockstep round by round.
    fn report(self, tcp_rates: &[f64]) -> OneHost {
        OneHost {
            transport: self.transport.name().to_string(),
            placement: self.placement.as_ref().map(describe_placement),
            floor_round_trips_per_s: median(&self.floors),
            lockstep_steps_per_s: median(&self.rates),
            ratio_to_floor: median(&ratios(&self.rates, &self.floors)),
            ratio_to_tcp: median(&ratios(&self.rates, tcp_rates)),
            floor_rounds: self.floors,
            lockstep_rounds: self.rates,
        }
    }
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
    fn start(&self, circle: Circle) -> Result<(), String>;
    /// Stops every robot: in lockstep the loop then waits, idle.
    fn stop(&self) -> Result<(), String>;
    /// The stats of `node` of robot `robot` (0-based).
    fn stats(&self, robot: usize, node: Node) -> Result<NodeStats, String>;
}

/// Starts deployments: `robots` robots on one bus with `config`, stepped as `stepping`.
pub trait Launch {
    /// The nodes reach each other over `transport` (the supervisor's hub stays on TCP).
    fn launch(
        &self,
        config: &Config,
        stepping: Stepping,
        robots: usize,
        transport: LocalTransport,
    ) -> Result<Box<dyn Deployment>, String>;
}

/// Runs every part; `progress` gets one line per part as it starts.
pub fn run(
    options: &BenchOptions,
    launcher: &dyn Launch,
    progress: &dyn Fn(&str),
) -> Result<BenchReport, String> {
    let w = Windows::of(options.quick);
    // Floor and lockstep alternate in rounds, so that a slow spell of the machine weighs on
    // both; each figure is the median of its rounds, each ratio the median of the rounds'.
    let mut deployments = Vec::new();
    for d in [1, 0] {
        progress(&format!("starting the nodes for lockstep, d = {d}"));
        let mut config = Config::default_config().map_err(|e| e.to_string())?;
        config.control.estimate_delay_steps = d;
        deployments.push((
            d,
            launcher.launch(&config, Stepping::Lockstep, 1, LocalTransport::Tcp)?,
        ));
    }
    // The other one-host setups of lockstep d = 1, each beside its own floor in every round:
    // Unix sockets, and both transports with the nodes placed on CPUs.
    let placed = placement(&panto_runtime::realtime::allowed_cpus());
    let mut wanted = vec![(LocalTransport::Unix, None)];
    if let Some(p) = placed {
        wanted.extend([
            (LocalTransport::Tcp, Some(p)),
            (LocalTransport::Unix, Some(p)),
        ]);
    }
    let mut running = Vec::new();
    for (transport, placement) in wanted {
        let setup = Setup {
            transport,
            placement,
            floors: Vec::new(),
            rates: Vec::new(),
        };
        progress(&format!(
            "starting the nodes for lockstep, d = 1, {}",
            setup.name()
        ));
        let mut config = Config::default_config().map_err(|e| e.to_string())?;
        config.realtime = placement.unwrap_or_default();
        let deployment = launcher.launch(&config, Stepping::Lockstep, 1, transport)?;
        if placement.is_some() {
            granted(deployment.as_ref())?;
        }
        running.push((setup, deployment));
    }
    let mut floors: Vec<Floor> = Vec::new();
    let mut rates: Vec<Vec<f64>> = vec![Vec::new(); deployments.len()];
    for round in 1..=w.rounds {
        progress(&format!(
            "round {round}/{}: zenoh ping-pong, then lockstep d = 1 and d = 0; the same d = 1 {}",
            w.rounds,
            running
                .iter()
                .map(|(setup, _)| setup.name())
                .collect::<Vec<_>>()
                .join("; ")
        ));
        floors.push(floor::floor(
            options,
            w.warmup,
            w.floor,
            LocalTransport::Tcp,
            None,
        )?);
        for (i, (_, deployment)) in deployments.iter().enumerate() {
            rates[i].push(
                lockstep_rates(deployment.as_ref(), w.warmup, w.lockstep)?
                    .iter()
                    .sum(),
            );
            deployment.stop()?;
        }
        for (setup, deployment) in &mut running {
            setup.floors.push(
                floor::floor(
                    options,
                    w.warmup,
                    w.floor,
                    setup.transport,
                    setup.placement.as_ref(),
                )?
                .round_trips_per_s,
            );
            setup.rates.push(
                lockstep_rates(deployment.as_ref(), w.warmup, w.lockstep)?
                    .iter()
                    .sum::<f64>(),
            );
            deployment.stop()?;
        }
    }
    // The nodes stop here; the setups keep their figures.
    let setups: Vec<Setup> = running.into_iter().map(|(setup, _)| setup).collect();
    let floor_rates: Vec<f64> = floors.iter().map(|f| f.round_trips_per_s).collect();
    let median_floor = median(&floor_rates);
    let mut floor = floors
        .iter()
        .min_by(|a, b| {
            (a.round_trips_per_s - median_floor)
                .abs()
                .total_cmp(&(b.round_trips_per_s - median_floor).abs())
        })
        .cloned()
        .ok_or("no floor round")?;
    floor.round_trips_per_s = median_floor;
    floor.rounds = floor_rates.clone();
    let mut lockstep = Vec::new();
    let tcp_rates = rates[0].clone();
    for ((d, deployment), rounds) in deployments.iter().zip(rates) {
        let missing = deployment
            .stats(0, Node::Controller)
            .map(|s| s.controller().map_or(0, |c| c.estimates_missing))
            .unwrap_or(0);
        lockstep.push(Lockstep {
            d: *d,
            steps_per_s: median(&rounds),
            ratio_to_floor: median(&ratios(&rounds, &floor_rates)),
            estimates_missing: missing,
            rounds,
        });
    }
    drop(deployments);
    let tcp = Setup {
        transport: LocalTransport::Tcp,
        placement: None,
        floors: floor_rates.clone(),
        rates: tcp_rates.clone(),
    };
    let one_host = std::iter::once(tcp)
        .chain(setups)
        .map(|setup| setup.report(&tcp_rates))
        .collect();
    let mut realtime = Vec::new();
    for (i, rate) in std::iter::once(1000.0).chain(LADDER_HZ).enumerate() {
        let window = if i == 0 {
            w.realtime_1khz
        } else {
            w.realtime_ladder
        };
        progress(&format!(
            "realtime at {rate:.0} Hz, {:.0} s: a bare timer loop, then the nodes",
            window.as_secs_f64()
        ));
        let timer = local::timer_floor(rate, window);
        let mut r = realtime_run(launcher, rate, window, Default::default())?;
        r.timer_overrun_fraction = timer;
        realtime.push(r);
        if i == 0 {
            progress(&format!(
                "realtime at {rate:.0} Hz, {:.0} s, with SCHED_FIFO and locked memory",
                window.as_secs_f64()
            ));
            let mut r = realtime_run(launcher, rate, window, realtime_options())?;
            r.timer_overrun_fraction = timer;
            realtime.push(r);
        }
    }
    let highest_sustained_hz = realtime
        .iter()
        .filter(|r| r.sustained && r.options == Default::default())
        .map(|r| r.rate_hz)
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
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
    let mut scale: Vec<Scale> = Vec::new();
    for &robots in &options.scale {
        progress(&format!("scale: {robots} robot(s) in lockstep on one bus"));
        let config = Config::default_config().map_err(|e| e.to_string())?;
        let deployment =
            launcher.launch(&config, Stepping::Lockstep, robots, LocalTransport::Tcp)?;
        let per_robot = lockstep_rates(deployment.as_ref(), w.warmup, w.scale)?;
        scale.push(Scale {
            robots,
            aggregate_steps_per_s: per_robot.iter().sum(),
            per_robot_steps_per_s: per_robot,
            speedup: None,
        });
    }
    if let Some(one) = scale
        .iter()
        .find(|s| s.robots == 1)
        .map(|s| s.aggregate_steps_per_s)
    {
        for s in &mut scale {
            s.speedup = Some(s.aggregate_steps_per_s / one);
        }
    }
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

/// Round by round, `a` over `b` (rates of the same rounds).
fn ratios(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x / y).collect()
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

/// A long circle: the loop keeps stepping for the whole window.
pub fn long_circle(config: &Config) -> Circle {
    let mut circle = panto_sim::experiment::circle(config, 50e-6);
    circle.turns = 1e4;
    circle
}

/// Steps per second of each robot of `deployment` over `window`, after a long circle started
/// and `warmup`, from the plants' own step counters (the bench adds no traffic to the loop).
fn lockstep_rates(
    deployment: &dyn Deployment,
    warmup: Duration,
    window: Duration,
) -> Result<Vec<f64>, String> {
    let config = Config::default_config().map_err(|e| e.to_string())?;
    deployment.start(long_circle(&config))?;
    std::thread::sleep(warmup);
    let before = plant_steps(deployment)?;
    std::thread::sleep(window);
    let after = plant_steps(deployment)?;
    Ok(before
        .iter()
        .zip(&after)
        .map(|((s0, t0), (s1, t1))| {
            let dt = t1.duration_since(*t0).as_secs_f64();
            if dt > 0.0 {
                s1.saturating_sub(*s0) as f64 / dt
            } else {
                0.0
            }
        })
        .collect())
}

/// Each plant's step count, with when its reply came.
fn plant_steps(deployment: &dyn Deployment) -> Result<Vec<(u64, Instant)>, String> {
    (0..deployment.robots())
        .map(|r| {
            deployment
                .stats(r, Node::Plant)
                .map(|s| (s.steps, Instant::now()))
                .map_err(|e| format!("robot r{r}: {e}"))
        })
        .collect()
}

/// The realtime configuration at `rate_hz`: the DOB slowed to 200 rad/s, two steps of
/// estimate delay and a 6 ms estimate age limit, stable from 1 kHz up.
pub fn realtime_config(rate_hz: f64) -> Result<Config, String> {
    // From the paper's gains (ωn = 100 rad/s, velocity filter 314 rad/s): the shipped ones
    // are tuned for 10 kHz.
    let mut config = Config::paper_gains().map_err(|e| e.to_string())?;
    config.control.rate_hz = rate_hz;
    config.control.dob_gain_rad_s = 200.0;
    config.control.estimate_delay_steps = 2;
    config.control.max_estimate_age_s = 0.006;
    config
        .validate()
        .map_err(|e| format!("{rate_hz} Hz: {e}"))?;
    Controller::from_config(&config, Case::TaskDob.mode())
        .map_err(|e| format!("{rate_hz} Hz: {e}"))?;
    Ok(config)
}

fn realtime_run(
    launcher: &dyn Launch,
    rate_hz: f64,
    window: Duration,
    options: panto_model::RealtimeParams,
) -> Result<Realtime, String> {
    let mut config = realtime_config(rate_hz)?;
    config.realtime = options;
    let deployment = launcher.launch(&config, Stepping::Realtime, 1, LocalTransport::Tcp)?;
    let stats = |node: Node| deployment.stats(0, node);
    deployment.start(long_circle(&config))?;
    let before = stats(Node::Plant)?;
    let started = Instant::now();
    std::thread::sleep(window);
    let plant = stats(Node::Plant)?;
    let seconds = started.elapsed().as_secs_f64();
    let controller = stats(Node::Controller)?;
    let steps = plant.steps.saturating_sub(before.steps);
    let overruns = plant.overruns.saturating_sub(before.overruns);
    let trips_of = |s: &NodeStats| s.plant().map_or(0, |c| c.watchdog_trips);
    let trips = trips_of(&plant).saturating_sub(trips_of(&before));
    let controller = controller.controller().copied().unwrap_or_default();
    let overrun_fraction = if steps > 0 {
        overruns as f64 / steps as f64
    } else {
        1.0
    };
    Ok(Realtime {
        rate_hz,
        seconds,
        steps,
        overrun_fraction,
        latency_p50_us: plant.latency_p50_us,
        latency_p99_us: plant.latency_p99_us,
        latency_max_us: plant.latency_max_us,
        estimate_age_p50_us: controller.estimate_age_p50_us as f64,
        estimate_age_p99_us: controller.estimate_age_p99_us as f64,
        watchdog_trips: trips,
        sustained: steps > 0 && overrun_fraction < MAX_OVERRUN_FRACTION && trips == 0,
        timer_overrun_fraction: 0.0,
        options: plant.realtime.clone(),
    })
}

/// Writes `text` as the bench's Zenoh configuration in a fresh folder; returns its path.
pub fn write_zenoh_config(text: &str) -> Result<PathBuf, String> {
    let dir = std::env::temp_dir().join(format!("pantograph-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let path = dir.join("zenoh.json5");
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// Checks the options before anything starts.
pub fn check(options: &BenchOptions) -> Result<(), String> {
    if options.scale.iter().any(|&n| n == 0 || n > 64) {
        return Err("--scale: robot counts must be in 1..=64".into());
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
