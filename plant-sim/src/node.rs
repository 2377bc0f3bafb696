//! The plant node: a [`Drive`] on the bus ([`run`] puts the simulator there, [`run_drive`] any
//! drive). The loop, its safety rules, stats, liveliness and reset handling are the same for
//! every drive.
//!
//! Publishes Sensors(k) and Truth(k), takes Command(k), serves `stats` and `reset`, and holds a
//! liveliness token. Lockstep: waits for Command(k) before integrating (republishing Sensors(k)
//! every 200 ms for late joiners), so simulated time advances only while a controller answers.
//! Realtime: absolute deadlines every period, zero-order hold of the latest command, the
//! watchdog brakes when no fresh command came within `plant.watchdog_periods`.
//!
//! Each start is a new run (an epoch drawn from the clock), so the other nodes tell a restarted
//! plant from a late sample. In lockstep, a controller that falls silent while the mechanism
//! moves is asked whether it stopped (`stop` mid-circle): then the plant coasts to rest at zero
//! current, which is what `stop` means; else the step timeout brakes. The plant watches the
//! controllers' liveliness: while more than one controller of its robot is alive it follows
//! neither, brakes and flags
//! `CONTROLLER_CONFLICT` in Sensors. The e-stop (the drive's input or the node's own
//! [`EStopFile`]) brakes whatever the bus says, latched until a reset once it is released; a
//! drive fault brakes until a reset brings the drive up again. Every one of these rules is
//! decided by [`Safety`] and [`Hardware`]; this loop reads the clock, moves bytes and acts.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use panto_bus::{
    Answer, Bus, BusError, LivelinessWatch, Publisher, Queryable, StreamQos, Subscriber, Waited,
};
use panto_model::Config;
use panto_protocol::Stepping;
use panto_protocol::{
    keys, sensor_flags, Ack, BrakeReason, Command, ControllerStatus, Header, Node, NodeCounters,
    NodeStats, PlantCounters, RequestError, ResetRequest, Sensors, Truth,
};
use panto_runtime::epoch::fresh_epoch;
use panto_runtime::logging::RateLimit;
use panto_runtime::meters::{injected_counters, LatencyHistogram, RateMeter};
use panto_runtime::signals::is_set;

use crate::drive::{Drive, DriveError, Hardware, SimDrive, Stepped};
use crate::safety::{asks_for_zero_current, Action, Conflict, Deadlines, Safety, Silence};

/// Why the node stopped.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("plant: {0}")]
    Plant(String),
    #[error("drive: {0}")]
    Drive(#[from] DriveError),
    #[error(
        "lockstep is for simulation: the {0} drive runs in realtime only (--stepping realtime)"
    )]
    NoLockstep(&'static str),
}

/// What the plant node needs besides the bus.
#[derive(Debug, Clone)]
pub struct PlantNodeOptions {
    pub config: Config,
    pub robot: String,
    pub stepping: Stepping,
    pub seed: u64,
    /// Where the end effector starts, at rest.
    pub start_position_m: [f64; 2],
    /// The node's own e-stop input (see [`EStopFile`]), besides the drive's.
    pub estop_file: Option<PathBuf>,
}

/// What the plant node needs besides the bus and its drive.
#[derive(Debug, Clone)]
pub struct DriveNodeOptions {
    pub config: Config,
    pub robot: String,
    pub stepping: Stepping,
    /// Where a reset without a position puts the mechanism (a simulator's start; None for
    /// hardware, which stays where it is).
    pub reset_position_m: Option<[f64; 2]>,
    pub estop_file: Option<PathBuf>,
}

/// An e-stop input read from a file, the way a GPIO line appears under `/sys/class/gpio`:
/// pressed while the file exists and does not begin with `0`. Read at most every
/// [`ESTOP_POLL`], so a step costs no system call.
#[derive(Debug)]
pub struct EStopFile {
    path: PathBuf,
    read_at: Option<Instant>,
    pressed: bool,
}

/// How often the e-stop file is read.
pub const ESTOP_POLL: Duration = Duration::from_millis(10);

impl EStopFile {
    pub fn new(path: PathBuf) -> EStopFile {
        EStopFile {
            path,
            read_at: None,
            pressed: false,
        }
    }

    /// Whether the input is pressed, as last read (read again when [`ESTOP_POLL`] has passed).
    pub fn pressed(&mut self, now: Instant) -> bool {
        let due = self
            .read_at
            .is_none_or(|at| now.saturating_duration_since(at) >= ESTOP_POLL);
        if due {
            self.read_at = Some(now);
            self.pressed = match std::fs::read(&self.path) {
                Ok(bytes) => bytes.first() != Some(&b'0'),
                Err(_) => false,
            };
        }
        self.pressed
    }
}

pub use crate::REPUBLISH;
const POLL: Duration = Duration::from_millis(20);
/// How long the lockstep plant waits for the controller's status when it asks whether the
/// controller stopped on purpose.
const STATUS_WAIT: Duration = Duration::from_millis(200);
/// Publish instants remembered for latency, by step index modulo this.
const HISTORY: usize = 1024;

struct PlantNode<'a, D> {
    bus: &'a Bus,
    options: &'a DriveNodeOptions,
    hw: Hardware<D>,
    estop: Option<EStopFile>,
    sensors: Publisher<Sensors>,
    truth: Publisher<Truth>,
    commands: Subscriber<Command>,
    stats_q: Queryable,
    reset_q: Queryable,
    published_at: Vec<Option<(u64, Instant)>>,
    latency: LatencyHistogram,
    rate: RateMeter,
    /// Commands dropped in lockstep (of another run, ahead, or ignored during a conflict).
    stale: u64,
    overruns: u64,
    last_publish: Instant,
    safety: Safety,
    trip_warning: RateLimit,
    controllers: LivelinessWatch,
}

/// The simulator's node: runs until `shutdown` is raised.
pub fn run(bus: &Bus, options: &PlantNodeOptions, shutdown: &AtomicBool) -> Result<(), NodeError> {
    let drive = SimDrive::new(&options.config, options.start_position_m, options.seed)
        .map_err(NodeError::Plant)?;
    let node_options = DriveNodeOptions {
        config: options.config,
        robot: options.robot.clone(),
        stepping: options.stepping,
        reset_position_m: Some(options.start_position_m),
        estop_file: options.estop_file.clone(),
    };
    run_drive(bus, &node_options, drive, shutdown)
}

/// The plant node over `drive`, brought up (configure, activate) first and shut down
/// (deactivate, shutdown) last: runs until `shutdown` is raised.
pub fn run_drive<D: Drive>(
    bus: &Bus,
    options: &DriveNodeOptions,
    drive: D,
    shutdown: &AtomicBool,
) -> Result<(), NodeError> {
    let robot = options.robot.as_str();
    let name = drive.name();
    if options.stepping == Stepping::Lockstep && !drive.steps_on_demand() {
        return Err(NodeError::NoLockstep(name));
    }
    let hw = Hardware::bring_up(drive, options.config.control.period_s(), fresh_epoch())?;
    let mut node = PlantNode {
        bus,
        options,
        hw,
        estop: options.estop_file.clone().map(EStopFile::new),
        sensors: bus.publisher(&keys::sensors(robot), StreamQos::Control)?,
        truth: bus.publisher(&keys::truth(robot), StreamQos::Telemetry)?,
        commands: bus.subscriber(&keys::command(robot), 64)?,
        stats_q: bus.queryable(&keys::stats(robot, Node::Plant))?,
        reset_q: bus.queryable(&keys::reset(robot, Node::Plant))?,
        published_at: vec![None; HISTORY],
        latency: LatencyHistogram::new(),
        rate: RateMeter::new(),
        stale: 0,
        overruns: 0,
        last_publish: Instant::now(),
        safety: Safety::new(&options.config, Instant::now()),
        trip_warning: RateLimit::new(),
        controllers: bus.liveliness_watch(&keys::controller_instances(robot))?,
    };
    // The program applied them before its session opened; a library caller gets them here.
    apply_realtime(&options.config);
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, Node::Plant))?;
    tracing::info!(
        robot,
        stepping = options.stepping.name(),
        drive = name,
        run = node.hw.epoch(),
        zid = %bus.id(),
        "plant up"
    );
    node.publish()?;
    let ran = match options.stepping {
        Stepping::Lockstep => node.lockstep(shutdown),
        Stepping::Realtime => node.realtime(shutdown),
    };
    tracing::info!(steps = node.hw.drive().counters().steps, "plant stopping");
    // Power off whatever ended the loop.
    let shut = node.hw.shut_down();
    ran?;
    Ok(shut?)
}

impl<D: Drive> PlantNode<'_, D> {
    fn publish(&mut self) -> Result<(), BusError> {
        let stamp = (self.options.stepping == Stepping::Realtime).then(wall_clock_ns);
        let mut sensors = self.hw.sensors(stamp);
        if self.safety.conflict() {
            sensors.flags |= sensor_flags::CONTROLLER_CONFLICT;
        }
        let k = sensors.header.seq;
        self.published_at[k as usize % HISTORY] = Some((k, Instant::now()));
        self.last_publish = Instant::now();
        self.sensors.put(&sensors)?;
        match self.hw.truth(stamp) {
            Some(truth) => self.truth.put(&truth),
            None => Ok(()),
        }
    }

    /// Reads the e-stop inputs; when one is newly pressed, the brake is logged and recorded.
    /// True while the e-stop is latched.
    fn check_estop(&mut self) -> bool {
        let pressed = match &mut self.estop {
            Some(input) => input.pressed(Instant::now()),
            None => false,
        };
        if self.hw.check_estop(pressed) {
            let k = self.hw.step_index();
            tracing::error!(
                step = k,
                "e-stop pressed: zero torque until released and reset"
            );
            self.safety.note_brake(k, BrakeReason::EStop);
        }
        self.hw.estopped()
    }

    /// One period on `command` (None: brake for `reason`); a fault the drive reports on the
    /// way is logged and recorded once.
    fn step(&mut self, command: Option<&Command>, reason: BrakeReason) -> Stepped {
        let had_fault = self.hw.fault().is_some();
        let stepped = self.hw.step(command, reason);
        if !had_fault {
            if let Some(fault) = self.hw.fault() {
                tracing::error!(
                    step = self.hw.step_index(),
                    state = ?self.hw.state(),
                    "drive fault: {fault}; zero torque until a reset"
                );
                self.safety
                    .note_brake(self.hw.step_index(), BrakeReason::DriveFault);
            }
        }
        stepped
    }

    fn note_command(&mut self, command: &Command) {
        let k = command.header.seq;
        if let Some((seq, at)) = self.published_at[k as usize % HISTORY] {
            if seq == k {
                self.latency.push(at.elapsed());
            }
        }
    }

    fn lockstep(&mut self, shutdown: &AtomicBool) -> Result<(), NodeError> {
        while !is_set(shutdown) {
            self.serve()?;
            if self.check_estop() && self.hw.is_moving() {
                self.brake_to_rest(BrakeReason::EStop, shutdown)?;
            }
            if self.check_controllers() {
                // Two controllers: no command is followed; the robot is brought to rest.
                let (_, ignored) = self.commands.latest();
                self.stale += ignored;
                if self.hw.is_moving() {
                    self.brake_to_rest(BrakeReason::ControllerConflict, shutdown)?;
                }
                if self.last_publish.elapsed() >= REPUBLISH {
                    self.publish()?;
                }
                std::thread::sleep(POLL);
                continue;
            }
            let k = self.hw.step_index();
            match self
                .commands
                .wait_for(self.hw.epoch(), k, POLL, &mut self.stale)
            {
                Waited::Found(command) => {
                    self.note_command(&command);
                    self.step(Some(&command), BrakeReason::ControllerGone);
                    self.safety.stepped(Instant::now());
                    self.rate.tick();
                    self.publish()?;
                }
                Waited::Ahead(_) => self.stale += 1,
                Waited::TimedOut => {
                    let alive = self.controllers.alive().len();
                    let moving = self.hw.is_moving();
                    match self.safety.silence(Instant::now(), k, moving, alive) {
                        Silence::Wait => {}
                        Silence::Ask | Silence::Brake(BrakeReason::ControllerSilent)
                            if self.controller_asks_for_zero_current() =>
                        {
                            self.coast_to_rest(shutdown)?;
                        }
                        Silence::Ask => {}
                        Silence::Brake(reason) => self.brake_to_rest(reason, shutdown)?,
                    }
                    if self.last_publish.elapsed() >= REPUBLISH {
                        self.publish()?;
                    }
                }
            }
        }
        Ok(())
    }

    /// Lockstep, moving, no command: whether the controller says it stopped (zero current, see
    /// [`asks_for_zero_current`]). No answer within [`STATUS_WAIT`] (hung, stopped with
    /// SIGSTOP) or a reply that does not decode is a no.
    fn controller_asks_for_zero_current(&self) -> bool {
        let key = keys::status(&self.options.robot);
        match self
            .bus
            .get::<Ack, ControllerStatus>(&key, None, STATUS_WAIT)
        {
            Ok(Answer::Replies(replies)) => replies
                .iter()
                .any(|r| r.as_ref().is_ok_and(|s| asks_for_zero_current(s.motion))),
            Ok(Answer::Unmatched) => false,
            Err(e) => {
                tracing::debug!("asking the controller's status: {e}");
                false
            }
        }
    }

    /// Lockstep: the controller stopped while the mechanism moves (`stop` mid-circle means zero
    /// current): the plant steps at zero current on its behalf, publishing each step, until the
    /// mechanism is at rest, for at most `BRAKE_LIMIT_S` of simulated time. No trip: the
    /// controller asked for it.
    fn coast_to_rest(&mut self, shutdown: &AtomicBool) -> Result<(), NodeError> {
        let k = self.hw.step_index();
        let steps = self.step_to_rest(None, shutdown)?;
        tracing::info!(
            step = k,
            coasted_steps = steps,
            at_rest = !self.hw.is_moving(),
            "the controller stopped while the mechanism moved: coasted to rest at zero current"
        );
        Ok(())
    }

    /// Lockstep, no command within the step timeout while moving (the controller is gone),
    /// or two controllers: zero torque, stepping alone (publishing each step) until the
    /// mechanism is at rest, for at most `BRAKE_LIMIT_S` of simulated time.
    fn brake_to_rest(
        &mut self,
        reason: BrakeReason,
        shutdown: &AtomicBool,
    ) -> Result<(), NodeError> {
        let k = self.hw.step_index();
        tracing::warn!(
            step = k,
            timeout_s = self.options.config.plant.step_timeout_s,
            "{}: braking to rest (zero torque)",
            reason.describe()
        );
        match reason {
            // Recorded when it latched; not a trip of the step timeout.
            BrakeReason::EStop => {}
            _ => self.safety.braking_to_rest(k, reason),
        }
        let steps = self.step_to_rest(Some(reason), shutdown)?;
        tracing::warn!(
            step = self.hw.step_index(),
            braked_steps = steps,
            at_rest = !self.hw.is_moving(),
            "braked; waiting for a controller"
        );
        Ok(())
    }

    /// Steps alone at zero current (a brake for `brake`'s reason, or None: a coast), publishing
    /// each step, until the mechanism is at rest or `BRAKE_LIMIT_S` of simulated time has
    /// passed; the step timeout counts from the end. Returns the steps taken.
    fn step_to_rest(
        &mut self,
        brake: Option<BrakeReason>,
        shutdown: &AtomicBool,
    ) -> Result<u64, NodeError> {
        let limit = self.safety.brake_limit_steps();
        let mut steps = 0;
        while self.hw.is_moving() && steps < limit && !is_set(shutdown) {
            match brake {
                Some(reason) => {
                    self.step(None, reason);
                }
                None => self.hw.coast(),
            }
            self.publish()?;
            steps += 1;
            if steps % 256 == 0 {
                // Stats and resets stay answered while braking.
                self.serve()?;
            }
        }
        self.safety.braked_to_rest(Instant::now());
        Ok(steps)
    }

    fn realtime(&mut self, shutdown: &AtomicBool) -> Result<(), NodeError> {
        let period = Duration::from_secs_f64(self.options.config.control.period_s());
        let watchdog = self.options.config.plant.watchdog_periods;
        let mut deadlines = Deadlines::new(period, Instant::now());
        while !is_set(shutdown) {
            self.serve()?;
            self.check_controllers();
            self.check_estop();
            while let Some(command) = self.commands.try_recv() {
                self.take_command(command);
            }
            let k = self.hw.step_index();
            match self.safety.realtime_step(self.hw.epoch(), k) {
                Action::Step(c) => {
                    self.step(Some(&c), BrakeReason::Watchdog);
                }
                Action::Brake { tripped } => {
                    if tripped {
                        if let Some(suppressed) = self.trip_warning.allow() {
                            tracing::warn!(
                                step = k,
                                trips = self.safety.watchdog_trips,
                                suppressed,
                                "no fresh command for {watchdog} periods: zero torque (watchdog)"
                            );
                        }
                    }
                    self.step(None, BrakeReason::Watchdog);
                }
            }
            self.rate.tick();
            self.publish()?;
            // Until the next tick, commands are taken as they arrive (not at the tick), so
            // that the latency measured is the loop's, not the tick's.
            if let Some(next) = deadlines.after_step(Instant::now()) {
                while let Some(left) = next.checked_duration_since(Instant::now()) {
                    if left.is_zero() {
                        break;
                    }
                    if let Some(command) = self.commands.recv_timeout(left) {
                        self.take_command(command);
                    }
                }
            }
            self.overruns = deadlines.overruns;
        }
        Ok(())
    }

    /// Realtime: files a received command with the safety core.
    fn take_command(&mut self, command: Command) {
        if self.safety.take_command(self.hw.epoch(), command) {
            self.note_command(&command);
        }
    }

    /// Polls the controllers' liveliness; true while more than one is alive.
    fn check_controllers(&mut self) -> bool {
        if self.controllers.poll() {
            let alive = self.controllers.alive();
            match self.safety.controllers_alive(alive.len()) {
                Some(Conflict::Began) => tracing::warn!(
                    controllers = ?alive,
                    "{} controllers alive for this robot: following neither, braking",
                    alive.len()
                ),
                Some(Conflict::Ended) => {
                    tracing::warn!("one controller again: following its commands")
                }
                None => {}
            }
        }
        self.safety.conflict()
    }

    fn serve(&mut self) -> Result<(), NodeError> {
        while let Some(request) = self.stats_q.try_next() {
            request.reply(&self.stats())?;
        }
        while let Some(request) = self.reset_q.try_next() {
            // Only a query of its own key carrying a `ResetRequest`: a wildcard or empty
            // query (a user looking around) is refused and the run goes on.
            let outcome = match self.reset_q.command::<ResetRequest>(&request) {
                Ok(r) => {
                    let position = r.position_m.or(self.options.reset_position_m);
                    let pressed = match &mut self.estop {
                        // Read now, not as last polled: a reset is never let through by a
                        // stale reading.
                        Some(input) => {
                            input.read_at = None;
                            input.pressed(Instant::now())
                        }
                        None => false,
                    };
                    match self.hw.reset(r.header.epoch, position, r.seed, pressed) {
                        Ok(()) => {
                            self.safety.reset(Instant::now());
                            self.latency.clear();
                            self.published_at.iter_mut().for_each(|p| *p = None);
                            self.publish()?;
                            Ok(())
                        }
                        Err((field, reason)) => Err(RequestError::new(field, reason)),
                    }
                }
                Err(refused) => Err(refused),
            };
            request.reply(&Ack::of(Header::new(0, wall_clock_ns()), outcome))?;
        }
        Ok(())
    }

    fn stats(&self) -> NodeStats {
        let (p50, p99, max) = self.latency.percentiles();
        let s = self.hw.drive().counters();
        NodeStats {
            header: Header::new(self.hw.step_index(), wall_clock_ns()),
            node: Node::Plant,
            stepping: self.options.stepping,
            uptime_s: self.rate.uptime_s(),
            steps: s.steps,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self.commands.decode_errors(),
            stale_samples: self.stale + self.safety.stale,
            overruns: self.overruns,
            latency_p50_us: p50,
            latency_p99_us: p99,
            latency_max_us: max,
            bad_requests: self.reset_q.bad_requests(),
            realtime: panto_runtime::realtime::applied(),
            injected: injected_counters(&[self.commands.injected()]),
            counters: NodeCounters::Plant(PlantCounters {
                saturated_steps: s.saturated_steps,
                refused_steps: s.refused_steps,
                braked_steps: s.braked_steps,
                watchdog_trips: self.safety.watchdog_trips,
                commands_late: self.safety.commands_late(),
                controllers_alive: self.controllers.alive().len() as u64,
                controller_conflicts: self.safety.controller_conflicts,
                last_brake: self.safety.last_brake,
            }),
        }
    }
}

/// Nanoseconds since the Unix epoch (realtime stamps and stats only, never in step logic).
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The `[realtime]` options of this node, once per process (see [`panto_runtime::realtime`]):
/// called from the loop's thread before the session opens, they hold for zenoh's threads too.
pub fn apply_realtime(config: &Config) -> panto_protocol::RealtimeApplied {
    let rt = &config.realtime;
    panto_runtime::realtime::apply(&panto_runtime::realtime::RealtimeRequest::new(
        rt.fifo_priority,
        rt.lock_memory,
        rt.plant_cpus.cpus(),
    ))
}
