//! `pantograph bench`: the loop's speed, measured in one run against Zenoh's own round trip.
//!
//! 1. **Floor**: a plain Zenoh ping-pong between two processes ([`panto_bus::pingpong`]) with
//!    the payload sizes of Sensors and Command and the nodes' session settings (the same
//!    Zenoh configuration file, QoS and `ZENOH_RUNTIME`).
//! 2. **Lockstep** across processes (plant-sim, observer, controller; d = 1 and d = 0): steps
//!    per second, and its ratio to the floor's round trips per second. Floor and lockstep
//!    alternate in rounds (5, or 2 with `--quick`) and the medians are reported.
//! 3. **Realtime** at 1 kHz, then at higher rates until one is not sustained: overrun
//!    fraction, command latency (plant publishes Sensors(k) → Command(k) arrives at the
//!    plant), and the age of the estimate the controller used.
//! 4. **In-process** closed loop, each of the paper's four cases, on one thread.
//! 5. **Scale**: 1, 2, 4, 8 robots (one plant, observer and controller each) on one bus, in
//!    lockstep: aggregate and per-robot steps per second.
//!
//! Every part measures a window after a warm-up, from the nodes' own counters (stats
//! queries), so the supervisor adds no subscriber, and no traffic, to the loop it measures.

use std::hint::black_box;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use panto_controller::{Case, Circle, Controller, Trajectory};
use panto_model::Config;
use panto_plant_sim::Plant;
use panto_protocol::{encode, Command, Header, NodeStats};
use serde::{Deserialize, Serialize};

use crate::client::{BusOptions, Client};
use crate::closed_loop::ClosedLoop;
use crate::distributed::start_circle;
use crate::launcher::{free_endpoint, LaunchOptions, NodeSet, SMALL_RUNTIME};

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// A few seconds per part instead of the full windows.
    pub quick: bool,
    /// Where plant-sim, observer and controller are.
    pub bin_dir: PathBuf,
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
    pub scale: Vec<Scale>,
}

/// Runs every part; `progress` gets one line per part as it starts.
pub fn run(options: &BenchOptions, progress: &dyn Fn(&str)) -> Result<BenchReport, String> {
    let w = Windows::of(options.quick);
    // Floor and lockstep alternate in rounds, so that a slow spell of the machine weighs on
    // both; each figure is the median of its rounds, each ratio the median of the rounds'.
    let mut deployments = Vec::new();
    for d in [1, 0] {
        progress(&format!("starting the nodes for lockstep, d = {d}"));
        let mut config = Config::default_config().map_err(|e| e.to_string())?;
        config.control.estimate_delay_steps = d;
        deployments.push((d, Deployment::launch(options, &config, "lockstep", 1)?));
    }
    let mut floors: Vec<Floor> = Vec::new();
    let mut rates: Vec<Vec<f64>> = vec![Vec::new(); deployments.len()];
    for round in 1..=w.rounds {
        progress(&format!(
            "round {round}/{}: zenoh ping-pong, then lockstep d = 1 and d = 0",
            w.rounds
        ));
        floors.push(floor(options, &w)?);
        for (i, (_, deployment)) in deployments.iter().enumerate() {
            rates[i].push(
                deployment
                    .lockstep_rates(w.warmup, w.lockstep)?
                    .iter()
                    .sum(),
            );
            deployment.stop()?;
        }
    }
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
    for ((d, deployment), rounds) in deployments.iter().zip(rates) {
        let missing = deployment.robots[0]
            .stats("controller")
            .map(|s| counter(&s, "estimates_missing"))
            .unwrap_or(0);
        let ratios: Vec<f64> = rounds
            .iter()
            .zip(&floor_rates)
            .map(|(steps, trips)| steps / trips)
            .collect();
        lockstep.push(Lockstep {
            d: *d,
            steps_per_s: median(&rounds),
            ratio_to_floor: median(&ratios),
            estimates_missing: missing,
            rounds,
        });
    }
    drop(deployments);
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
        let timer = timer_floor(rate, window);
        let mut r = realtime_run(options, rate, window)?;
        r.timer_overrun_fraction = timer;
        realtime.push(r);
    }
    let highest_sustained_hz = realtime
        .iter()
        .filter(|r| r.sustained)
        .map(|r| r.rate_hz)
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
    progress("in-process closed loop, one thread");
    let in_process = Case::ALL
        .into_iter()
        .map(|case| in_process(case, w.in_process))
        .collect::<Result<Vec<_>, _>>()?;
    let mut scale: Vec<Scale> = Vec::new();
    for &robots in &options.scale {
        progress(&format!("scale: {robots} robot(s) in lockstep on one bus"));
        let config = Config::default_config().map_err(|e| e.to_string())?;
        let deployment = Deployment::launch(options, &config, "lockstep", robots)?;
        let per_robot = deployment.lockstep_rates(w.warmup, w.scale)?;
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

/// The ZENOH_RUNTIME the nodes get: the user's, else one worker per pool.
pub fn zenoh_runtime() -> String {
    std::env::var("ZENOH_RUNTIME").unwrap_or_else(|_| SMALL_RUNTIME.to_string())
}

/// Sizes of an encoded Sensors and an encoded Command in the middle of a run (postcard's
/// integers are variable length, so late steps and clock-drawn run numbers are longest).
pub fn payload_sizes() -> Result<(usize, usize), String> {
    let config = Config::default_config().map_err(|e| e.to_string())?;
    let mut plant =
        Plant::from_config(&config, config.trajectory.center_m, 1).map_err(|e| e.to_string())?;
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

/// A child process killed (and reaped) when dropped.
struct Reaped(Option<Child>);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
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

fn floor(options: &BenchOptions, w: &Windows) -> Result<Floor, String> {
    let (request_bytes, reply_bytes) = payload_sizes()?;
    let endpoint = free_endpoint().map_err(|e| format!("no free loopback port: {e}"))?;
    let tag = format!("p{}", std::process::id());
    let common = |role: &str| {
        vec![
            role.to_string(),
            "--tag".into(),
            tag.clone(),
            "--request-bytes".into(),
            request_bytes.to_string(),
            "--reply-bytes".into(),
            reply_bytes.to_string(),
        ]
    };
    let mut pong_args = common("pong");
    pong_args.extend(["--listen".into(), endpoint.clone()]);
    let start = |args: &[String], stdout: Stdio| {
        peer(options, args)
            .stdout(stdout)
            .spawn()
            .map_err(|e| format!("starting {}: {e}", options.peer_program.display()))
    };
    let mut pong = Reaped(Some(start(&pong_args, Stdio::null())?));
    let mut ping_args = common("ping");
    ping_args.extend([
        "--connect".into(),
        endpoint,
        "--warmup".into(),
        format!("{}s", w.warmup.as_secs_f64()),
        "--duration".into(),
        format!("{}s", w.floor.as_secs_f64()),
    ]);
    let mut ping = Reaped(Some(start(&ping_args, Stdio::piped())?));
    let limit = w.warmup + w.floor + Duration::from_secs(30);
    let out = wait_output(&mut ping, limit)?;
    let report: PingReport = serde_json::from_str(out.trim())
        .map_err(|e| format!("the ping printed no report ({e}): {out:?}"))?;
    // The ping's last request stops the pong; it is killed if it did not.
    if let Some(child) = pong.0.as_mut() {
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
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

/// Waits (bounded) for a child that prints its result on stdout, and returns what it printed.
fn wait_output(child: &mut Reaped, limit: Duration) -> Result<String, String> {
    let Some(process) = child.0.as_mut() else {
        return Err("no process".into());
    };
    let deadline = Instant::now() + limit;
    let status = loop {
        match process.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            Ok(None) => return Err(format!("the ping did not finish within {limit:?}")),
            Err(e) => return Err(format!("waiting for the ping: {e}")),
        }
    };
    let mut out = String::new();
    if let Some(mut stdout) = process.stdout.take() {
        stdout
            .read_to_string(&mut out)
            .map_err(|e| format!("reading the ping's report: {e}"))?;
    }
    if !status.success() {
        return Err(format!("the ping failed ({status})"));
    }
    Ok(out)
}

/// A long circle: the loop keeps stepping for the whole window.
fn long_circle(config: &Config) -> Circle {
    let mut circle = crate::experiment::circle(config, 50e-6);
    circle.turns = 1e4;
    circle
}

/// Robots on one bus, the supervisor's session the hub (a router, as `pantograph up`).
struct Deployment {
    robots: Vec<Client>,
    _nodes: Vec<NodeSet>,
    dir: PathBuf,
    config: Config,
}

impl Drop for Deployment {
    fn drop(&mut self) {
        // Nodes first (NodeSet's drop), then their configuration file.
        self._nodes.clear();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Deployment {
    fn launch(
        options: &BenchOptions,
        config: &Config,
        stepping: &str,
        robots: usize,
    ) -> Result<Deployment, String> {
        let dir = std::env::temp_dir().join(format!(
            "pantograph-bench-{}-{}",
            std::process::id(),
            next_id()
        ));
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let config_path = dir.join("robot.toml");
        let text = toml::to_string(config).map_err(|e| e.to_string())?;
        std::fs::write(&config_path, text)
            .map_err(|e| format!("{}: {e}", config_path.display()))?;
        let hub = free_endpoint().map_err(|e| format!("no free loopback port: {e}"))?;
        let client = Client::connect(
            &BusOptions {
                config_file: Some(options.zenoh.clone()),
                mode: Some("router".into()),
                listen: vec![hub.clone()],
                ..Default::default()
            },
            "r0",
        )
        .map_err(|e| e.to_string())?;
        let mut deployment = Deployment {
            robots: Vec::new(),
            _nodes: Vec::new(),
            dir,
            config: *config,
        };
        for i in 0..robots {
            let name = format!("r{i}");
            let nodes = NodeSet::launch(&LaunchOptions {
                bin_dir: options.bin_dir.clone(),
                robot: name.clone(),
                stepping: stepping.to_string(),
                config: Some(config_path.clone()),
                zenoh: Some(options.zenoh.clone()),
                hub: hub.clone(),
                plant_args: vec![],
                controller_args: vec!["--case".into(), Case::TaskDob.name().into()],
                observer_args: vec![],
            })?;
            deployment._nodes.push(nodes);
            let mut robot = client.for_robot(&name);
            // Eight robots stepping flat out on two cores answer requests late, not never.
            robot.timeout = Duration::from_secs(10);
            deployment.robots.push(robot);
        }
        for robot in &deployment.robots {
            robot
                .wait_alive(
                    &["plant", "observer", "controller"],
                    Duration::from_secs(30),
                )
                .map_err(|e| format!("robot {}: {e}", robot.robot))?;
        }
        Ok(deployment)
    }

    /// Stops every robot: in lockstep the loop then waits, idle.
    fn stop(&self) -> Result<(), String> {
        for robot in &self.robots {
            robot
                .trajectory(panto_protocol::TrajectoryCommand::Stop)
                .map_err(|e| format!("robot {}: {e}", robot.robot))?;
        }
        Ok(())
    }

    /// Starts a long circle on every robot (task-dob, from a reset).
    fn start(&self) -> Result<(), String> {
        let circle = long_circle(&self.config);
        for (i, robot) in self.robots.iter().enumerate() {
            start_circle(robot, circle, Case::TaskDob, 1 + i as u64, false)
                .map_err(|e| format!("robot {}: {e}", robot.robot))?;
        }
        Ok(())
    }

    /// Steps per second of each robot over the window, after the warm-up.
    fn lockstep_rates(&self, warmup: Duration, window: Duration) -> Result<Vec<f64>, String> {
        self.start()?;
        std::thread::sleep(warmup);
        let before = self.plant_steps()?;
        std::thread::sleep(window);
        let after = self.plant_steps()?;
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
    fn plant_steps(&self) -> Result<Vec<(u64, Instant)>, String> {
        self.robots
            .iter()
            .map(|r| {
                r.stats("plant")
                    .map(|s| (s.steps, Instant::now()))
                    .map_err(|e| format!("robot {}: {e}", r.robot))
            })
            .collect()
    }
}

fn next_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

fn counter(stats: &NodeStats, name: &str) -> u64 {
    stats.counter(name).unwrap_or(0)
}

/// The realtime configuration at `rate_hz`: the DOB slowed to 200 rad/s, two steps of
/// estimate delay and a 6 ms estimate age limit, stable from 1 kHz up.
pub fn realtime_config(rate_hz: f64) -> Result<Config, String> {
    let mut config = Config::default_config().map_err(|e| e.to_string())?;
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
    options: &BenchOptions,
    rate_hz: f64,
    window: Duration,
) -> Result<Realtime, String> {
    let config = realtime_config(rate_hz)?;
    let deployment = Deployment::launch(options, &config, "realtime", 1)?;
    let robot = &deployment.robots[0];
    let stats = |node: &str| robot.stats(node).map_err(|e| e.to_string());
    deployment.start()?;
    let before = stats("plant")?;
    let started = Instant::now();
    std::thread::sleep(window);
    let plant = stats("plant")?;
    let seconds = started.elapsed().as_secs_f64();
    let controller = stats("controller")?;
    let steps = plant.steps.saturating_sub(before.steps);
    let overruns = plant.overruns.saturating_sub(before.overruns);
    let trips =
        counter(&plant, "watchdog_trips").saturating_sub(counter(&before, "watchdog_trips"));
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
        estimate_age_p50_us: counter(&controller, "estimate_age_p50_us") as f64,
        estimate_age_p99_us: counter(&controller, "estimate_age_p99_us") as f64,
        watchdog_trips: trips,
        sustained: steps > 0 && overrun_fraction < MAX_OVERRUN_FRACTION && trips == 0,
        timer_overrun_fraction: 0.0,
    })
}

/// A loop that does nothing but sleep to absolute deadlines at `rate_hz`, with the plant's
/// rule: a tick more than a whole period late is an overrun (and the schedule restarts from
/// now). Returns overruns per tick: what the machine's timer and scheduler allow any loop.
pub fn timer_floor(rate_hz: f64, window: Duration) -> f64 {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let end = Instant::now() + window;
    let mut next = Instant::now() + period;
    let (mut ticks, mut overruns) = (0u64, 0u64);
    while Instant::now() < end {
        ticks += 1;
        let now = Instant::now();
        if now > next + period {
            overruns += 1;
            next = now + period;
        } else {
            if let Some(left) = next.checked_duration_since(now) {
                std::thread::sleep(left);
            }
            next += period;
        }
    }
    overruns as f64 / ticks.max(1) as f64
}

/// The closed loop of `case` in this thread for `window`: steps per second; then the control
/// side alone (observer and controller, as a robot would run them) on the sensor samples of
/// the same loop, recorded first.
pub fn in_process(case: Case, window: Duration) -> Result<InProcess, String> {
    let config = Config::default_config().map_err(|e| e.to_string())?;
    let trajectory = Trajectory::Circle(long_circle(&config));
    let fresh = || ClosedLoop::new(&config, case.mode(), trajectory, 1).map_err(|e| e.to_string());
    let mut sim = fresh()?;
    // Warm caches and the branch predictor (bounded in time: a debug build is slow).
    let warm = Instant::now();
    while warm.elapsed() < window / 5 {
        for _ in 0..100 {
            black_box(sim.step());
        }
    }
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed() < window {
        for _ in 0..1000 {
            black_box(sim.step());
        }
        steps += 1000;
    }
    let steps_per_s = steps as f64 / start.elapsed().as_secs_f64();

    // The same run's sensor samples (at most 10 s of simulated time), then only the control
    // side on them, with the loop's estimate delay.
    let recorded = steps.min(100_000) as usize;
    let mut sim = fresh()?;
    let sensors: Vec<_> = (0..recorded).map(|_| sim.step().sensors).collect();
    let mut observer = panto_observer::Observer::from_config(&config);
    let mut controller =
        Controller::from_config(&config, case.mode()).map_err(|e| e.to_string())?;
    controller
        .set_trajectory(trajectory)
        .map_err(|e| e.to_string())?;
    let d = config.control.estimate_delay_steps as usize;
    let mut estimates = std::collections::VecDeque::with_capacity(d + 1);
    let start = Instant::now();
    for s in &sensors {
        estimates.push_back(observer.step(s));
        let delayed = if estimates.len() > d {
            estimates.pop_front()
        } else {
            None
        };
        black_box(controller.step(s, delayed.as_ref()));
    }
    let control_steps_per_s = sensors.len() as f64 / start.elapsed().as_secs_f64();
    Ok(InProcess {
        case: case.name().to_string(),
        steps_per_s,
        control_steps_per_s,
    })
}

/// The table for people.
pub fn table(r: &BenchReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let m = &r.machine;
    let _ = writeln!(
        out,
        "machine: {} ({} cores), {}; {}{}",
        m.cpu,
        m.cores,
        m.os,
        m.transport,
        if m.quick { "; --quick" } else { "" }
    );
    let f = &r.floor;
    let _ = writeln!(
        out,
        "\n{:<46} {:>14} {:>22}",
        "part", "rate", "latency p50 / p99 / max"
    );
    let _ = writeln!(
        out,
        "{:<46} {:>10.0} rt/s {:>8.1} / {:.1} / {:.1} µs",
        format!(
            "floor: zenoh ping-pong ({} B / {} B)",
            f.request_bytes, f.reply_bytes
        ),
        f.round_trips_per_s,
        f.rtt_p50_us,
        f.rtt_p99_us,
        f.rtt_max_us
    );
    let rounds = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.0}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let _ = writeln!(out, "{:<46} rounds: {}", "", rounds(&f.rounds));
    for l in &r.lockstep {
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  {:.2} of the floor{}; rounds: {}",
            format!("lockstep, 3 processes, d = {}", l.d),
            l.steps_per_s,
            l.ratio_to_floor,
            if l.estimates_missing > 0 {
                format!(" ({} steps without estimate)", l.estimates_missing)
            } else {
                String::new()
            },
            rounds(&l.rounds)
        );
    }
    for rt in &r.realtime {
        let _ = writeln!(
            out,
            "{:<46} {:>7.3} % overruns (timer alone {:.3} %) {:>6.1} / {:.1} / {:.1} µs; estimate age {:.0} / {:.0} µs{}",
            format!("realtime {:.0} Hz, {:.0} s", rt.rate_hz, rt.seconds),
            100.0 * rt.overrun_fraction,
            100.0 * rt.timer_overrun_fraction,
            rt.latency_p50_us,
            rt.latency_p99_us,
            rt.latency_max_us,
            rt.estimate_age_p50_us,
            rt.estimate_age_p99_us,
            match (rt.sustained, rt.watchdog_trips) {
                (true, _) => String::new(),
                (false, 0) => "  not sustained".into(),
                (false, n) => format!("  not sustained ({n} watchdog trips)"),
            }
        );
    }
    let _ = writeln!(
        out,
        "{:<46} {}",
        "realtime, highest rate sustained",
        r.highest_sustained_hz
            .map_or("none".to_string(), |hz| format!("{hz:.0} Hz"))
    );
    for p in &r.in_process {
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  (observer + controller alone {:.0} steps/s)",
            format!("in-process closed loop, {}, one core", p.case),
            p.steps_per_s,
            p.control_steps_per_s
        );
    }
    for s in &r.scale {
        let low = s
            .per_robot_steps_per_s
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let high = s.per_robot_steps_per_s.iter().copied().fold(0.0, f64::max);
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  {}; per robot {:.0}–{:.0}",
            format!("scale: {} robot(s), lockstep, aggregate", s.robots),
            s.aggregate_steps_per_s,
            s.speedup
                .map_or("(no 1-robot run)".to_string(), |x| format!("×{x:.2}")),
            low,
            high
        );
    }
    out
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
}

/// Runs one end; the ping returns its report.
pub fn run_peer(
    options: &PeerOptions,
    shutdown: &std::sync::atomic::AtomicBool,
) -> Result<Option<PingReport>, String> {
    let bus = panto_bus::Bus::open(&BusOptions {
        config_file: options.zenoh.clone(),
        listen: options.listen.clone(),
        connect: options.connect.clone(),
        ..Default::default()
    })
    .map_err(|e| e.to_string())?;
    if !options.ping {
        panto_bus::pingpong::pong(&bus, &options.tag, options.reply_bytes, shutdown)
            .map_err(|e| e.to_string())?;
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
    )
    .map_err(|e| e.to_string())?;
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
    for (binary, _) in crate::launcher::NODE_BINARIES {
        let path: &Path = &options.bin_dir.join(binary);
        if !path.is_file() {
            return Err(format!(
                "{} not found: build it with `cargo build --release --workspace` or set PANTOGRAPH_BIN_DIR",
                path.display()
            ));
        }
    }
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

    #[test]
    fn the_timer_floor_counts_ticks_lost() {
        // 1 kHz for 50 ms: a fraction in [0, 1] (this machine's figure, not asserted).
        let f = timer_floor(1000.0, Duration::from_millis(50));
        assert!((0.0..=1.0).contains(&f), "{f}");
    }

    fn report() -> BenchReport {
        BenchReport {
            machine: Machine {
                cpu: "cpu".into(),
                cores: 2,
                os: "linux".into(),
                transport: "loopback".into(),
                zenoh_runtime: SMALL_RUNTIME.into(),
                quick: true,
            },
            floor: Floor {
                round_trips_per_s: 4000.0,
                rtt_p50_us: 200.0,
                rtt_p99_us: 800.0,
                rtt_max_us: 9000.0,
                round_trips: 8000,
                lost: 0,
                request_bytes: 48,
                reply_bytes: 43,
                rounds: vec![3900.0, 4100.0],
            },
            lockstep: vec![Lockstep {
                d: 1,
                steps_per_s: 3400.0,
                ratio_to_floor: 0.85,
                rounds: vec![3300.0, 3500.0],
                estimates_missing: 2,
            }],
            realtime: vec![Realtime {
                rate_hz: 1000.0,
                seconds: 3.0,
                steps: 3000,
                overrun_fraction: 0.002,
                latency_p50_us: 400.0,
                latency_p99_us: 2000.0,
                latency_max_us: 9000.0,
                estimate_age_p50_us: 1000.0,
                estimate_age_p99_us: 2000.0,
                watchdog_trips: 3,
                sustained: false,
                timer_overrun_fraction: 0.001,
            }],
            highest_sustained_hz: None,
            in_process: vec![InProcess {
                case: "task-dob".into(),
                steps_per_s: 300_000.0,
                control_steps_per_s: 1e6,
            }],
            scale: vec![Scale {
                robots: 4,
                aggregate_steps_per_s: 9000.0,
                per_robot_steps_per_s: vec![2000.0, 2500.0, 2200.0, 2300.0],
                speedup: None,
            }],
        }
    }

    #[test]
    fn the_table_names_every_part() {
        let t = table(&report());
        for text in [
            "floor: zenoh ping-pong (48 B / 43 B)",
            "rounds: 3900 4100",
            "lockstep, 3 processes, d = 1",
            "0.85 of the floor (2 steps without estimate); rounds: 3300 3500",
            "realtime 1000 Hz, 3 s",
            "0.200 % overruns (timer alone 0.100 %)",
            "not sustained (3 watchdog trips)",
            "highest rate sustained               none",
            "in-process closed loop, task-dob, one core",
            "(observer + controller alone 1000000 steps/s)",
            "scale: 4 robot(s), lockstep, aggregate",
            "(no 1-robot run); per robot 2000–2500",
            "--quick",
        ] {
            assert!(t.contains(text), "{text:?} missing from\n{t}");
        }
    }

    #[test]
    fn the_json_has_the_documented_keys() {
        let v = serde_json::to_value(report()).unwrap();
        for key in ["round_trips_per_s", "rtt_p50_us", "rtt_p99_us"] {
            assert!(v["floor"][key].is_number(), "floor.{key}");
        }
        for key in ["d", "steps_per_s", "ratio_to_floor"] {
            assert!(v["lockstep"][0][key].is_number(), "lockstep.{key}");
        }
        for key in [
            "rate_hz",
            "overrun_fraction",
            "latency_p50_us",
            "latency_p99_us",
        ] {
            assert!(v["realtime"][0][key].is_number(), "realtime.{key}");
        }
        assert!(v["in_process"][0]["case"].is_string());
        assert!(v["in_process"][0]["steps_per_s"].is_number());
        assert!(v["scale"][0]["robots"].is_number());
        assert!(v["scale"][0]["aggregate_steps_per_s"].is_number());
    }
}
