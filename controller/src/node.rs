//! The controller node: the [`Controller`] on the bus.
//!
//! Takes Sensors(k) and Estimate(k − d), publishes Command(k), and serves `trajectory`
//! (circle, hold, path, stop), `path` (a timed path uploaded in parts, checked on a thread of
//! its own so that neither the steps nor the other requests wait for it), `config`
//! (measurement, DOB, gains), `status`, `stats` and `reset`. Requests are validated before
//! anything changes; a refusal names the field at fault.
//!
//! What is received goes through the [`Inbox`], which decides (without the bus or the clock)
//! which samples are answered and which estimate each step uses; a plant restart it reports
//! starts the controller afresh, its trajectory stopped. At start the node refuses to run when
//! another controller of the robot is alive.
//!
//! Steps run on zenoh's receive thread ([`Bus::subscribe_inline`]): Sensors(k) is answered
//! where it was read, with no hand-off to another thread, as zenoh's own `z_pong` answers. The
//! node's thread serves the requests ([`Bus::requests`]) and ends a wait for an estimate that
//! ran out; both share the node's state behind one lock that nothing holds across a wait.
//!
//! Lockstep: the controller answers only while a trajectory is moving or holding, so the
//! plant's simulated time stands still when the robot is stopped or a circle has ended; in DOB
//! mode a step waits (bounded) for Estimate(k − d), and is taken when it arrives. Realtime: it
//! answers every sample, with the newest estimate (the controller's own freshness check fades
//! stale ones out).

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use panto_bus::node::Shared;
use panto_bus::{Bus, BusError, Publisher, Request, Requests, StreamCounters, StreamQos};
use panto_model::Config;
use panto_protocol::Stepping;
use panto_protocol::{
    keys, Ack, Command, ConfigReply, ConfigRequest, ControllerChange, ControllerCounters,
    ControllerEvent, ControllerStatus, Estimate, Header, MotionState, Node, NodeCounters,
    NodeStats, RequestError, ResetRequest, Sensors, TrajectoryCommand,
};
use panto_runtime::logging::RateLimit;
use panto_runtime::meters::{injected_counters, LatencyHistogram, RateMeter};
use panto_runtime::signals::is_set;

use crate::inbox::{Admit, Inbox, Notice, Selection, ESTIMATE_WAIT};
use crate::requests::{apply_config, fresh_change};
use crate::start::refuse_a_second_controller;
use crate::upload::Uploads;
use crate::{Controller, Mode, StabilityError};

mod paths;

use paths::Checked;

const POLL: Duration = Duration::from_millis(20);
/// Changes queued for announcement between two steps, at most.
const MAX_UNANNOUNCED: usize = 256;

/// Why the node stopped.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Unstable(#[from] StabilityError),
    #[error(transparent)]
    Start(#[from] crate::start::StartError),
}

/// What the controller answers, each on its own key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Service {
    Trajectory,
    Path,
    Config,
    Status,
    Stats,
    Reset,
}

struct ControllerNode {
    config: Config,
    stepping: Stepping,
    controller: Controller,
    commands: Publisher<Command>,
    /// State changes, each published with the first step it applies to (for recordings).
    events: Publisher<ControllerEvent>,
    /// Changes made since the last step, announced with the next one.
    unannounced: Vec<ControllerChange>,
    /// The configuration as TOML, carried by each `Fresh` event.
    config_toml: String,
    events_dropped: u64,
    events_warn: RateLimit,
    sensors: Option<StreamCounters<Sensors>>,
    estimates: Option<StreamCounters<Estimate>>,
    inbox: Inbox,
    /// Lockstep: the step that waits for Estimate(k − d), taken when it arrives or the wait
    /// runs out.
    waiting: Option<Waiting>,
    last_command: Option<Command>,
    /// The newest sample not answered (lockstep, while stopped): answered as soon as a
    /// trajectory starts.
    pending: Option<Sensors>,
    last_seq: u64,
    compute: LatencyHistogram,
    /// Age of the estimate each step saw, Sensors(k) seq minus Estimate seq, in µs: the
    /// observer's round trip, wherever it runs.
    estimate_age: LatencyHistogram,
    rate: RateMeter,
    /// The newest sample admitted: where a stopped robot is.
    last_sensors: Option<Sensors>,
    uploads: Uploads,
    /// Checks of uploaded paths, each on a thread of its own, answer here.
    checks: (Sender<Checked>, Receiver<Checked>),
}

/// A sample whose step waits for its estimate.
#[derive(Debug, Clone, Copy)]
struct Waiting {
    sensors: Sensors,
    since: Instant,
    until: Instant,
}

/// Runs until `shutdown` is raised.
pub fn run(
    bus: &Bus,
    config: &Config,
    robot: &str,
    stepping: Stepping,
    mode: Mode,
    exclusive: bool,
    shutdown: &AtomicBool,
) -> Result<(), NodeError> {
    if exclusive {
        refuse_a_second_controller(bus, robot, shutdown)?;
    }
    let node = ControllerNode {
        config: *config,
        stepping,
        controller: Controller::from_config(config, mode)?,
        commands: bus.publisher(&keys::command(robot), StreamQos::Control)?,
        events: bus.publisher(&keys::controller_event(robot), StreamQos::Telemetry)?,
        unannounced: Vec::with_capacity(8),
        config_toml: toml::to_string(config).unwrap_or_default(),
        events_dropped: 0,
        events_warn: RateLimit::new(),
        sensors: None,
        estimates: None,
        inbox: Inbox::new(config.control.estimate_delay_steps),
        waiting: None,
        last_command: None,
        pending: None,
        last_seq: 0,
        compute: LatencyHistogram::new(),
        estimate_age: LatencyHistogram::new(),
        rate: RateMeter::new(),
        last_sensors: None,
        uploads: Uploads::default(),
        checks: std::sync::mpsc::channel(),
    };
    // Shared by the receive callbacks that step it and this thread; nothing holding it waits
    // on a receive thread.
    let node = Shared::new(node);
    node.lock().fresh();
    // The program applied them before its session opened; a library caller gets them here.
    apply_realtime(config);
    // Steps run where the sample is read (no hand-off to this thread): Sensors(k) in, and
    // Command(k) out, on zenoh's receive thread, as zenoh's own ping-pong answers.
    let sensors = bus.subscribe_inline(
        &keys::sensors(robot),
        node.step_with(ControllerNode::on_sensors),
    )?;
    let estimates = bus.subscribe_inline(
        &keys::estimate(robot),
        node.step_with(ControllerNode::on_estimate),
    )?;
    {
        let mut n = node.lock();
        n.sensors = Some(sensors.counters());
        n.estimates = Some(estimates.counters());
    }
    let mut requests = bus.requests(&[
        (Service::Trajectory, keys::trajectory(robot)),
        (Service::Path, keys::path(robot)),
        (Service::Config, keys::config(robot)),
        (Service::Status, keys::status(robot)),
        (Service::Stats, keys::stats(robot, Node::Controller)),
        (Service::Reset, keys::reset(robot, Node::Controller)),
    ])?;
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, Node::Controller))?;
    let _instance = bus.liveliness_token(&keys::controller_instance(robot, &bus.id()))?;
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "controller up");
    while !is_set(shutdown) {
        // Woken by a request, or when a step's wait for its estimate runs out.
        let timeout = node
            .lock()
            .waiting
            .map_or(POLL, |w| w.until.saturating_duration_since(Instant::now()))
            .min(POLL);
        let request = requests.next_timeout(timeout);
        if let Some(e) = node.take_failure() {
            return Err(e.into());
        }
        let mut n = node.lock();
        if let Some((service, request)) = request {
            n.serve(service, request, &mut requests)?;
        }
        n.answer_checks()?;
        n.resume()?;
    }
    // The callbacks go first: nothing steps once the loop has ended.
    drop((sensors, estimates));
    tracing::info!(
        steps = node.lock().controller.stats().steps,
        "controller stopping"
    );
    Ok(())
}

impl ControllerNode {
    /// After a sample was admitted: a plant restart starts the controller afresh, and nothing
    /// answered in another run is repeated.
    fn on_run(&mut self, restarted: Option<u32>) {
        self.log_notices();
        if restarted.is_some() {
            self.restart_controller();
            self.last_command = None;
            self.pending = None;
        }
    }

    fn log_notices(&mut self) {
        for notice in self.inbox.notices() {
            match notice {
                Notice::PlantRestarted { old, new, seq } => tracing::warn!(
                    old_run = old,
                    new_run = new,
                    step = seq,
                    "the plant restarted: controller state reset, trajectory stopped"
                ),
                Notice::ObserverLost { want, step } => tracing::warn!(
                    step,
                    "no Estimate({want}) within {:?}: stepping without the observer (the DOB fades out)",
                    ESTIMATE_WAIT
                ),
                Notice::ObserverBack { step } => tracing::warn!(
                    step,
                    "estimates are back: waiting for Estimate(k − d) again"
                ),
            }
        }
    }

    /// A fresh controller with the same mode and gains, stopped.
    fn restart_controller(&mut self) {
        let (mode, control) = (self.controller.mode(), *self.controller.control());
        match Controller::from_config(&self.config, mode) {
            Ok(mut c) => {
                if let Err(e) = c.set_gains(control.kp_per_s2, control.kv_per_s) {
                    tracing::warn!("gains not carried over the plant restart: {e}");
                }
                self.controller = c;
                self.fresh();
            }
            Err(e) => {
                tracing::warn!("controller kept, trajectory stopped: {e}");
                self.controller.stop();
                self.announce(ControllerChange::Trajectory(TrajectoryCommand::Stop));
            }
        }
        self.estimate_age.clear();
    }

    fn on_sensors(&mut self, s: Sensors) -> Result<(), BusError> {
        if let Some(w) = self.waiting {
            if w.sensors.header == s.header {
                // The plant republished the step that waits for its estimate.
                return Ok(());
            }
        }
        match self.inbox.admit(&s) {
            Admit::Drop => Ok(()),
            // Answered already: the same command again, no second step.
            Admit::Repeat => match self.last_command.filter(|c| c.header.seq == s.header.seq) {
                Some(last) => self.commands.put(&last),
                None => self.answer(s),
            },
            Admit::Use { restarted } => {
                self.on_run(restarted);
                self.last_sensors = Some(s);
                self.answer(s)
            }
        }
    }

    fn answer(&mut self, s: Sensors) -> Result<(), BusError> {
        let seq = s.header.seq;
        let answering = match self.stepping {
            Stepping::Realtime => true,
            Stepping::Lockstep => matches!(
                self.controller.motion_state(seq),
                MotionState::Moving | MotionState::Holding
            ),
        };
        if !answering {
            self.pending = Some(s);
            return Ok(());
        }
        self.pending = None;
        self.step(s)
    }

    fn on_estimate(&mut self, e: Estimate) -> Result<(), BusError> {
        self.inbox.remember(e);
        self.resume()
    }

    /// Takes the waiting step if its estimate came or its wait ran out.
    fn resume(&mut self) -> Result<(), BusError> {
        match self.waiting.take() {
            Some(w) => self.step_since(w.sensors, w.since),
            None => Ok(()),
        }
    }

    fn step(&mut self, s: Sensors) -> Result<(), BusError> {
        // A sample that replaces one still waiting (the plant restarted or was reset).
        if self.waiting.take().is_some() {
            self.inbox.stale += 1;
        }
        self.step_since(s, Instant::now())
    }

    /// Steps on `s`, received at `received`, once its estimate is there (lockstep: else it
    /// waits, see [`Self::resume`]).
    fn step_since(&mut self, s: Sensors, received: Instant) -> Result<(), BusError> {
        let seq = s.header.seq;
        let estimate = match self.stepping {
            Stepping::Realtime => self.inbox.newest_estimate(),
            Stepping::Lockstep => {
                let dob = self.controller.mode().dob;
                match self.inbox.estimate_for(seq, dob, received, Instant::now()) {
                    Selection::Ready(estimate) => {
                        self.log_notices();
                        estimate
                    }
                    Selection::Wait { until } => {
                        self.waiting = Some(Waiting {
                            sensors: s,
                            since: received,
                            until,
                        });
                        return Ok(());
                    }
                }
            }
        };
        for change in self.unannounced.drain(..) {
            self.events.put(&ControllerEvent {
                header: s.header,
                change,
            })?;
        }
        if let Some(e) = estimate.filter(|e| e.header.seq <= seq) {
            let period_us = self.controller.control().period_s() * 1e6;
            self.estimate_age
                .push_us((seq - e.header.seq) as f64 * period_us);
        }
        let command = self.controller.step(&s, estimate.as_ref());
        self.commands.put(&command)?;
        self.compute.push(received.elapsed());
        self.rate.tick();
        self.last_seq = seq;
        self.last_command = Some(command);
        Ok(())
    }

    fn serve(
        &mut self,
        service: Service,
        request: Request,
        requests: &mut Requests<Service>,
    ) -> Result<(), BusError> {
        match service {
            Service::Trajectory => self.on_trajectory(&request, requests.command(&request)),
            Service::Path => {
                let admitted = requests.command(&request);
                self.on_path(request, admitted)
            }
            Service::Config => self.on_config(&request, requests.command(&request)),
            Service::Status => request.reply(&self.status()),
            Service::Stats => request.reply(&self.stats(requests.bad_requests())),
            Service::Reset => self.on_reset(&request, requests.command(&request)),
        }
    }

    /// Measurement, DOB and gains: only a query of this key carrying a request (one that
    /// changes nothing reads them); the reply says the values in force either way.
    fn on_config(
        &mut self,
        request: &Request,
        admitted: Result<ConfigRequest, RequestError>,
    ) -> Result<(), BusError> {
        let outcome = admitted.and_then(|r| {
            apply_config(&mut self.controller, &r).map(|()| {
                let reads_only = r.measurement.is_none()
                    && r.dob.is_none()
                    && r.kp_per_s2.is_none()
                    && r.kv_per_s.is_none();
                if !reads_only {
                    self.announce(ControllerChange::Config(r));
                }
            })
        });
        let mode = self.controller.mode();
        let control = self.controller.control();
        let (accepted, reason) = match outcome {
            Ok(()) => (true, String::new()),
            Err(refused) => (false, refused.to_string()),
        };
        request.reply(&ConfigReply {
            header: Header::new(self.last_seq, 0),
            accepted,
            reason,
            measurement: mode.measurement,
            dob: mode.dob,
            kp_per_s2: control.kp_per_s2,
            kv_per_s: control.kv_per_s,
            rate_hz: control.rate_hz,
            estimate_delay_steps: control.estimate_delay_steps,
        })
    }

    /// A reset to step 0 in the run the request names: only a query of this key carrying a
    /// `ResetRequest` (absent mode fields keep the mode); a wildcard or empty query (a user
    /// looking around) is refused and the run goes on.
    fn on_reset(
        &mut self,
        request: &Request,
        admitted: Result<ResetRequest, RequestError>,
    ) -> Result<(), BusError> {
        let outcome = admitted.and_then(|r| {
            let current = self.controller.mode();
            let mode = Mode {
                measurement: r.measurement.unwrap_or(current.measurement),
                dob: r.dob.unwrap_or(current.dob),
            };
            let c = Controller::from_config(&self.config, mode)
                .map_err(|e| RequestError::new("dob", e.to_string()))?;
            self.controller = c;
            self.fresh();
            self.estimate_age.clear();
            self.last_command = None;
            self.pending = None;
            self.last_sensors = None;
            self.waiting = None;
            self.last_seq = 0;
            self.inbox.reset(Some(r.header.epoch));
            Ok(())
        });
        request.reply(&Ack::of(Header::new(0, 0), outcome))
    }

    /// Queues a change for the next step's announcement. A trajectory right after another
    /// replaces it (only the last one acts); past `MAX_UNANNOUNCED` changes without a step (a
    /// client flooding a stopped lockstep controller) further ones are counted, not queued,
    /// and a replay of this run will say where it differs.
    fn announce(&mut self, change: ControllerChange) {
        if let (Some(last @ ControllerChange::Trajectory(_)), ControllerChange::Trajectory(_)) =
            (self.unannounced.last_mut(), &change)
        {
            *last = change;
            return;
        }
        if self.unannounced.len() >= MAX_UNANNOUNCED {
            self.events_dropped += 1;
            if let Some(suppressed) = self.events_warn.allow() {
                tracing::warn!(
                    dropped = self.events_dropped,
                    suppressed,
                    "too many changes without a step: not announced (a recording of this run will not replay)"
                );
            }
            return;
        }
        self.unannounced.push(change);
    }

    /// Announces a fresh controller (what came before it no longer matters).
    fn fresh(&mut self) {
        let fresh = fresh_change(
            &self.controller,
            self.stepping == Stepping::Lockstep,
            self.config_toml.clone(),
        );
        self.unannounced.clear();
        self.unannounced.push(fresh);
    }

    fn status(&self) -> ControllerStatus {
        let mode = self.controller.mode();
        let seq = self.pending.map_or(self.last_seq, |s| s.header.seq);
        ControllerStatus {
            header: Header::new(seq, 0).in_epoch(self.inbox.run().unwrap_or(0)),
            measurement: mode.measurement,
            dob: mode.dob,
            dob_weight: self.controller.dob_weight(),
            motion: self.controller.motion_state(seq),
            start_seq: self.controller.start_seq(),
            trajectory_time_s: self.controller.path_time(seq).unwrap_or(0.0),
            trajectory_duration_s: self.controller.trajectory().map_or(0.0, |t| t.duration_s()),
            position_m: self.controller.position_m(seq).or_else(|| {
                self.last_sensors
                    .map(|s| self.controller.measured_position_m(&s))
            }),
            line: self.controller.line(seq),
            feed_override: self.controller.feed().map_or(1.0, |f| f.share),
            paused: self.controller.feed().is_some_and(|f| f.paused),
        }
    }

    fn stats(&self, bad_requests: u64) -> NodeStats {
        let (p50, p99, max) = self.compute.percentiles();
        let (age_p50, age_p99, age_max) = self.estimate_age.percentiles();
        let s = self.controller.stats();
        let inbox = &self.inbox;
        NodeStats {
            header: Header::new(self.last_seq, 0),
            node: Node::Controller,
            stepping: self.stepping,
            uptime_s: self.rate.uptime_s(),
            steps: s.steps,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self
                .sensors
                .as_ref()
                .map_or(0, StreamCounters::decode_errors)
                + self
                    .estimates
                    .as_ref()
                    .map_or(0, StreamCounters::decode_errors),
            stale_samples: inbox.stale,
            overruns: 0,
            latency_p50_us: p50,
            latency_p99_us: p99,
            latency_max_us: max,
            bad_requests,
            realtime: panto_runtime::realtime::applied(),
            injected: injected_counters(&[
                self.sensors.as_ref().and_then(StreamCounters::injected),
                self.estimates.as_ref().and_then(StreamCounters::injected),
            ]),
            counters: NodeCounters::Controller(ControllerCounters {
                saturated: s.saturated,
                faults: s.faults,
                estimates_fresh: s.estimates_fresh,
                estimates_stale: s.estimates_stale,
                estimates_missing: inbox.missing_estimates,
                estimate_age_p50_us: age_p50.round() as u64,
                estimate_age_p99_us: age_p99.round() as u64,
                estimate_age_max_us: age_max.round() as u64,
                sensors_lost: inbox.sensor_order.lost,
                sensors_late: inbox.sensor_order.late,
                estimates_lost: inbox.estimate_order.lost,
                estimates_late: inbox.estimate_order.late,
                plant_restarts: inbox.plant_restarts,
                events_not_announced: self.events_dropped,
                invalid_readings: s.invalid_readings,
            }),
        }
    }
}

/// The `[realtime]` options of this node, once per process (see [`panto_runtime::realtime`]):
/// called from the loop's thread before the session opens, they hold for zenoh's threads too.
pub fn apply_realtime(config: &Config) -> panto_protocol::RealtimeApplied {
    let rt = &config.realtime;
    panto_runtime::realtime::apply(&panto_runtime::realtime::RealtimeRequest::new(
        rt.fifo_priority,
        rt.lock_memory,
        rt.controller_cpus.cpus(),
    ))
}
