//! The plant-sim node: the [`Plant`] on the bus.
//!
//! Publishes Sensors(k) and Truth(k), takes Command(k), serves `stats` and `reset`, and holds a
//! liveliness token. Lockstep: waits for Command(k) before integrating (republishing Sensors(k)
//! every 200 ms for late joiners), so simulated time advances only while a controller answers.
//! Realtime: absolute deadlines every period, zero-order hold of the latest command, the
//! watchdog brakes when no fresh command came within `plant.watchdog_periods`.
//!
//! Each start is a new run (an epoch drawn from the clock), so the other nodes tell a restarted
//! plant from a late sample. The plant watches the controllers' liveliness: while more than one
//! controller of its robot is alive it follows neither, brakes and flags
//! `CONTROLLER_CONFLICT` in Sensors.

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use panto_bus::node::{
    fresh_epoch, injected_counters, is_set, LatencyHistogram, RateMeter, Stepping,
};
use panto_bus::{
    Bus, BusError, LivelinessWatch, Publisher, Queryable, RateLimit, StreamQos, Subscriber, Waited,
};
use panto_model::Config;
use panto_protocol::{
    keys, sensor_flags, Ack, Arrival, Command, Header, NodeStats, ResetRequest, Sensors,
    StreamOrder, Truth,
};

use crate::{Plant, PlantError};

/// Why the node stopped.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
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
}

/// A waiting lockstep plant republishes its last sample this often, so that a subscriber that
/// joins while it waits (a recorder, a viewer) has the sample the next step answers.
pub const REPUBLISH: Duration = Duration::from_millis(200);
/// Longest the plant brakes on its own in lockstep, in simulated seconds.
const BRAKE_LIMIT_S: f64 = 5.0;
const POLL: Duration = Duration::from_millis(20);
/// Publish instants remembered for latency, by step index modulo this.
const HISTORY: usize = 1024;

struct PlantNode<'a> {
    options: &'a PlantNodeOptions,
    plant: Plant,
    sensors: Publisher<Sensors>,
    truth: Publisher<Truth>,
    commands: Subscriber<Command>,
    stats_q: Queryable,
    reset_q: Queryable,
    published_at: Vec<Option<(u64, Instant)>>,
    latency: LatencyHistogram,
    rate: RateMeter,
    stale: u64,
    overruns: u64,
    last_publish: Instant,
    /// When the plant last stepped on a command (lockstep step timeout).
    last_step: Instant,
    /// Times the watchdog (realtime) or the step timeout (lockstep) cut the torque.
    watchdog_trips: u64,
    trip_warning: RateLimit,
    braking: bool,
    /// Realtime: the order of the commands of this run (a late one never replaces the held).
    command_order: StreamOrder,
    controllers: LivelinessWatch,
    /// More than one controller alive: follow neither.
    conflict: bool,
    controller_conflicts: u64,
}

/// Runs until `shutdown` is raised.
pub fn run(bus: &Bus, options: &PlantNodeOptions, shutdown: &AtomicBool) -> Result<(), NodeError> {
    let robot = options.robot.as_str();
    let mut plant = Plant::from_config(&options.config, options.start_position_m, options.seed)?;
    plant.set_epoch(fresh_epoch());
    let mut node = PlantNode {
        options,
        plant,
        sensors: bus.publisher(&keys::sensors(robot), StreamQos::Control)?,
        truth: bus.publisher(&keys::truth(robot), StreamQos::Telemetry)?,
        commands: bus.subscriber(&keys::command(robot), 64)?,
        stats_q: bus.queryable(&keys::stats(robot, "plant"))?,
        reset_q: bus.queryable(&keys::reset(robot, "plant"))?,
        published_at: vec![None; HISTORY],
        latency: LatencyHistogram::new(),
        rate: RateMeter::new(),
        stale: 0,
        overruns: 0,
        last_publish: Instant::now(),
        last_step: Instant::now(),
        watchdog_trips: 0,
        trip_warning: RateLimit::new(),
        braking: false,
        command_order: StreamOrder::new(),
        controllers: bus.liveliness_watch(&keys::controller_instances(robot))?,
        conflict: false,
        controller_conflicts: 0,
    };
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, "plant"))?;
    tracing::info!(
        robot,
        stepping = options.stepping.name(),
        run = node.plant.epoch(),
        zid = %bus.id(),
        "plant-sim up"
    );
    node.publish()?;
    match options.stepping {
        Stepping::Lockstep => node.lockstep(shutdown)?,
        Stepping::Realtime => node.realtime(shutdown)?,
    }
    tracing::info!(steps = node.plant.stats().steps, "plant-sim stopping");
    Ok(())
}

impl PlantNode<'_> {
    fn publish(&mut self) -> Result<(), BusError> {
        let mut sensors = self.plant.sensors();
        if self.conflict {
            sensors.flags |= sensor_flags::CONTROLLER_CONFLICT;
        }
        let mut truth = self.plant.truth();
        if self.options.stepping == Stepping::Realtime {
            let now = wall_clock_ns();
            sensors.header.stamp_ns = now;
            truth.header.stamp_ns = now;
        }
        let k = sensors.header.seq;
        self.published_at[k as usize % HISTORY] = Some((k, Instant::now()));
        self.last_publish = Instant::now();
        self.sensors.put(&sensors)?;
        self.truth.put(&truth)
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
        let timeout = Duration::from_secs_f64(self.options.config.plant.step_timeout_s);
        while !is_set(shutdown) {
            self.serve()?;
            if self.check_controllers() {
                // Two controllers: no command is followed; the robot is brought to rest.
                let (_, ignored) = self.commands.latest();
                self.stale += ignored;
                if self.plant.is_moving() {
                    self.brake_to_rest("two controllers alive", shutdown)?;
                }
                if self.last_publish.elapsed() >= REPUBLISH {
                    self.publish()?;
                }
                std::thread::sleep(POLL);
                continue;
            }
            let k = self.plant.step_index();
            match self
                .commands
                .wait_for(self.plant.epoch(), k, POLL, &mut self.stale)
            {
                Waited::Found(command) => {
                    self.note_command(&command);
                    self.plant.step(&command);
                    self.last_step = Instant::now();
                    self.rate.tick();
                    self.publish()?;
                }
                Waited::Ahead(_) => self.stale += 1,
                Waited::TimedOut => {
                    // A live controller that stops answering has ended its motion (simulated
                    // time stands still meanwhile); with none alive, the robot is left moving.
                    if self.last_step.elapsed() >= timeout
                        && self.plant.is_moving()
                        && self.controllers.alive().is_empty()
                    {
                        let why = format!(
                            "no Command({k}) for {:.1} s while moving, and no controller alive",
                            timeout.as_secs_f64()
                        );
                        self.brake_to_rest(&why, shutdown)?;
                    }
                    if self.last_publish.elapsed() >= REPUBLISH {
                        self.publish()?;
                    }
                }
            }
        }
        Ok(())
    }

    /// Lockstep, no command within the step timeout while moving (the controller is gone),
    /// or two controllers: zero torque, stepping alone (publishing each step) until the
    /// mechanism is at rest, for at most `BRAKE_LIMIT_S` of simulated time.
    fn brake_to_rest(&mut self, why: &str, shutdown: &AtomicBool) -> Result<(), NodeError> {
        let k = self.plant.step_index();
        tracing::warn!(step = k, "{why}: braking to rest (zero torque)");
        self.watchdog_trips += 1;
        let limit = (BRAKE_LIMIT_S / self.options.config.control.period_s()).ceil() as u64;
        let mut steps = 0;
        while self.plant.is_moving() && steps < limit && !is_set(shutdown) {
            self.plant.brake();
            self.publish()?;
            steps += 1;
            if steps % 256 == 0 {
                // Stats and resets stay answered while braking.
                self.serve()?;
            }
        }
        tracing::warn!(
            step = self.plant.step_index(),
            braked_steps = steps,
            at_rest = !self.plant.is_moving(),
            "braked; waiting for a controller"
        );
        self.last_step = Instant::now();
        Ok(())
    }

    fn realtime(&mut self, shutdown: &AtomicBool) -> Result<(), NodeError> {
        let period = Duration::from_secs_f64(self.options.config.control.period_s());
        let watchdog = u64::from(self.options.config.plant.watchdog_periods);
        let mut held: Option<Command> = None;
        let mut next = Instant::now() + period;
        while !is_set(shutdown) {
            self.serve()?;
            if self.check_controllers() {
                held = None;
            }
            while let Some(command) = self.commands.try_recv() {
                self.take_command(command, &mut held);
            }
            let k = self.plant.step_index();
            // A command answers Sensors(seq); it is fresh while k − seq < watchdog.
            match held {
                Some(c)
                    if c.header.epoch == self.plant.epoch()
                        && c.header.seq <= k
                        && k - c.header.seq < watchdog =>
                {
                    self.plant.step(&c);
                    self.braking = false;
                }
                _ => {
                    if !self.braking && held.is_some() {
                        self.watchdog_trips += 1;
                        if let Some(suppressed) = self.trip_warning.allow() {
                            tracing::warn!(
                                step = k,
                                trips = self.watchdog_trips,
                                suppressed,
                                "no fresh command for {watchdog} periods: zero torque (watchdog)"
                            );
                        }
                    }
                    self.braking = true;
                    self.plant.brake();
                }
            }
            self.rate.tick();
            self.publish()?;
            let now = Instant::now();
            if now > next + period {
                // A whole period late: that tick is lost.
                self.overruns += 1;
                next = now + period;
            } else {
                // Until the next tick, commands are taken as they arrive (not at the tick),
                // so that the latency measured is the loop's, not the tick's.
                while let Some(left) = next.checked_duration_since(Instant::now()) {
                    if left.is_zero() {
                        break;
                    }
                    if let Some(command) = self.commands.recv_timeout(left) {
                        self.take_command(command, &mut held);
                    }
                }
                next += period;
            }
        }
        Ok(())
    }

    /// Realtime: files a received command; only a newer one of this run replaces the held.
    fn take_command(&mut self, command: Command, held: &mut Option<Command>) {
        if command.header.epoch != self.plant.epoch() {
            self.stale += 1;
            return;
        }
        match self.command_order.arrive(&command.header) {
            Arrival::NewRun | Arrival::Next { .. } => {
                self.note_command(&command);
                // Two controllers: nothing is held; else the newest replaces it.
                if self.conflict || held.replace(command).is_some() {
                    self.stale += 1;
                }
            }
            // Late: never replaces a newer command.
            Arrival::Late | Arrival::Repeat => {}
        }
    }

    /// Polls the controllers' liveliness; true while more than one is alive.
    fn check_controllers(&mut self) -> bool {
        if self.controllers.poll() {
            let alive = self.controllers.alive();
            let conflict = alive.len() > 1;
            if conflict && !self.conflict {
                self.controller_conflicts += 1;
                tracing::warn!(
                    controllers = ?alive,
                    "{} controllers alive for this robot: following neither, braking",
                    alive.len()
                );
            } else if !conflict && self.conflict {
                tracing::warn!("one controller again: following its commands");
            }
            self.conflict = conflict;
        }
        self.conflict
    }

    fn serve(&mut self) -> Result<(), NodeError> {
        while let Some(request) = self.stats_q.try_next() {
            request.reply(&self.stats())?;
        }
        while let Some(request) = self.reset_q.try_next() {
            let ack = match self.reset_q.decode::<ResetRequest>(&request) {
                Some(Ok(r)) => {
                    let position = r.position_m.unwrap_or(self.options.start_position_m);
                    match Plant::from_config(&self.options.config, position, r.seed) {
                        Ok(mut plant) => {
                            plant.set_epoch(r.header.epoch);
                            self.plant = plant;
                            self.last_step = Instant::now();
                            self.braking = false;
                            self.command_order.forget();
                            self.latency.clear();
                            self.published_at.iter_mut().for_each(|p| *p = None);
                            self.publish()?;
                            ack(true, String::new())
                        }
                        Err(e) => ack(false, format!("position_m: {e}")),
                    }
                }
                Some(Err(e)) => ack(false, format!("request: {e}")),
                None => ack(false, "request: a ResetRequest payload is required".into()),
            };
            request.reply(&ack)?;
        }
        Ok(())
    }

    fn stats(&self) -> NodeStats {
        let (p50, p99, max) = self.latency.percentiles();
        let s = self.plant.stats();
        NodeStats {
            header: Header::new(self.plant.step_index(), wall_clock_ns()),
            node: "plant".into(),
            stepping: self.options.stepping.name().into(),
            uptime_s: self.rate.uptime_s(),
            steps: s.steps,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self.commands.decode_errors(),
            stale_samples: self.stale,
            overruns: self.overruns,
            latency_p50_us: p50,
            latency_p99_us: p99,
            latency_max_us: max,
            counters: vec![
                ("saturated_steps".into(), s.saturated_steps),
                ("refused_steps".into(), s.refused_steps),
                ("braked_steps".into(), s.braked_steps),
                ("watchdog_trips".into(), self.watchdog_trips),
                ("commands_late".into(), self.command_order.late),
                (
                    "controllers_alive".into(),
                    self.controllers.alive().len() as u64,
                ),
                ("controller_conflicts".into(), self.controller_conflicts),
                ("bad_requests".into(), self.reset_q.bad_requests()),
            ]
            .into_iter()
            .chain(injected_counters(&[self.commands.injected()]))
            .collect(),
        }
    }
}

fn ack(accepted: bool, reason: String) -> Ack {
    Ack {
        header: Header::new(0, wall_clock_ns()),
        accepted,
        reason,
    }
}

/// Nanoseconds since the Unix epoch (realtime stamps and stats only, never in step logic).
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
