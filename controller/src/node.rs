//! The controller node: the [`Controller`] on the bus.
//!
//! Takes Sensors(k) and Estimate(k − d), publishes Command(k), and serves `trajectory`
//! (circle, hold, stop), `config` (measurement, DOB, gains), `status`, `stats` and `reset`.
//! Requests are validated before anything changes; a refusal names the field at fault.
//!
//! Lockstep: the controller answers only while a trajectory is moving or holding, so the
//! plant's simulated time stands still when the robot is stopped or a circle has ended; it
//! waits (bounded) for Estimate(k − d) in DOB mode. Realtime: it answers every sample, with the
//! newest estimate (the controller's own freshness check fades stale ones out).

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use panto_bus::node::{is_set, LatencyWindow, RateMeter, Stepping};
use panto_bus::{Bus, BusError, Publisher, Queryable, Request, StreamQos, Subscriber};
use panto_model::Config;
use panto_protocol::{
    keys, Ack, Command, ConfigReply, ConfigRequest, ControllerStatus, Estimate, Header,
    MotionState, NodeStats, ResetRequest, Sensors, TrajectoryCommand, TrajectoryRequest,
};

use crate::{Controller, Mode, StabilityError, Trajectory};

const POLL: Duration = Duration::from_millis(20);
/// Longest wait for Estimate(k − d) in lockstep before stepping without it (shorter than the
/// plant's default step timeout, so that a dead observer never trips the plant).
const ESTIMATE_WAIT: Duration = Duration::from_secs(1);

/// Why the node stopped.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Unstable(#[from] StabilityError),
}

struct ControllerNode<'a> {
    config: &'a Config,
    stepping: Stepping,
    controller: Controller,
    commands: Publisher<Command>,
    sensors: Subscriber<Sensors>,
    estimates: Subscriber<Estimate>,
    queries: [Queryable; 5],
    recent: VecDeque<Estimate>,
    last_command: Option<Command>,
    /// The newest sample not answered (lockstep, while stopped): answered as soon as a
    /// trajectory starts.
    pending: Option<Sensors>,
    last_seq: u64,
    /// The run being controlled, and the one a reset pinned (samples of other runs are stale).
    epoch: Option<u32>,
    pinned: Option<u32>,
    stale: u64,
    missing_estimates: u64,
    /// Lockstep: the Estimate(k − d) that did not come within `ESTIMATE_WAIT`. Until a newer
    /// estimate arrives the controller steps without waiting (the DOB fades out), so a dead
    /// observer never slows the loop.
    observer_lost: Option<u64>,
    compute: LatencyWindow,
    /// Age of the estimate each step saw, Sensors(k) seq minus Estimate seq, in µs: the
    /// observer's round trip, wherever it runs.
    estimate_age: LatencyWindow,
    rate: RateMeter,
}

/// Runs until `shutdown` is raised.
pub fn run(
    bus: &Bus,
    config: &Config,
    robot: &str,
    stepping: Stepping,
    mode: Mode,
    shutdown: &AtomicBool,
) -> Result<(), NodeError> {
    let _token = bus.liveliness_token(&keys::alive(robot, "controller"))?;
    let mut node = ControllerNode {
        config,
        stepping,
        controller: Controller::from_config(config, mode)?,
        commands: bus.publisher(&keys::command(robot), StreamQos::Control)?,
        sensors: bus.subscriber(&keys::sensors(robot), 64)?,
        estimates: bus.subscriber(&keys::estimate(robot), 256)?,
        queries: [
            bus.queryable(&keys::trajectory(robot))?,
            bus.queryable(&keys::config(robot))?,
            bus.queryable(&keys::status(robot))?,
            bus.queryable(&keys::stats(robot, "controller"))?,
            bus.queryable(&keys::reset(robot, "controller"))?,
        ],
        recent: VecDeque::with_capacity(64),
        last_command: None,
        pending: None,
        last_seq: 0,
        epoch: None,
        pinned: None,
        stale: 0,
        missing_estimates: 0,
        observer_lost: None,
        compute: LatencyWindow::new(4096),
        estimate_age: LatencyWindow::new(4096),
        rate: RateMeter::new(),
    };
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "controller up");
    while !is_set(shutdown) {
        node.serve()?;
        let sample = match stepping {
            Stepping::Lockstep => node.sensors.recv_timeout(POLL),
            Stepping::Realtime => match node.sensors.latest() {
                (Some(s), skipped) => {
                    node.stale += skipped;
                    Some(s)
                }
                (None, _) => node.sensors.recv_timeout(POLL),
            },
        };
        if let Some(s) = sample {
            node.on_sensors(s)?;
        }
    }
    tracing::info!(steps = node.controller.stats().steps, "controller stopping");
    Ok(())
}

impl ControllerNode<'_> {
    fn on_sensors(&mut self, s: Sensors) -> Result<(), BusError> {
        let seq = s.header.seq;
        if self.pinned.is_some_and(|e| e != s.header.epoch) {
            self.stale += 1;
            return Ok(());
        }
        if self.epoch != Some(s.header.epoch) {
            // A new run: nothing cached from the old one may answer it (estimates of this run
            // that came before its first sample stay).
            let epoch = s.header.epoch;
            self.epoch = Some(epoch);
            self.recent.retain(|e| e.header.epoch == epoch);
            self.last_command = None;
            self.pending = None;
        }
        // The plant republishes Sensors(k) while it waits: answer again, do not step again.
        if let Some(last) = self.last_command.filter(|c| c.header.seq == seq) {
            return self.commands.put(&last);
        }
        if self.last_command.is_some() && seq < self.last_seq && seq != 0 {
            self.stale += 1;
            return Ok(());
        }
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

    fn step(&mut self, s: Sensors) -> Result<(), BusError> {
        let received = Instant::now();
        let seq = s.header.seq;
        let estimate = self.estimate_for(seq);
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

    /// Lockstep: Estimate(seq − d), waited for; realtime: the newest one.
    fn estimate_for(&mut self, seq: u64) -> Option<Estimate> {
        while let Some(e) = self.estimates.try_recv() {
            self.remember(e);
        }
        match self.stepping {
            Stepping::Realtime => self
                .recent
                .back()
                .copied()
                .filter(|e| Some(e.header.epoch) == self.epoch),
            Stepping::Lockstep => {
                let d = u64::from(self.config.control.estimate_delay_steps);
                if !self.controller.mode().dob || seq < d {
                    return None;
                }
                let want = seq - d;
                let epoch = self.epoch.unwrap_or(0);
                if let Some(lost) = self.observer_lost {
                    // Back as soon as an estimate newer than the one that never came arrives
                    // (only a live observer sends it); never wait meanwhile.
                    if self
                        .recent
                        .iter()
                        .any(|e| e.header.epoch == epoch && e.header.seq >= lost)
                    {
                        self.observer_lost = None;
                        tracing::warn!(
                            step = seq,
                            "estimates are back: waiting for Estimate(k − d) again"
                        );
                    } else {
                        self.missing_estimates += 1;
                        return None;
                    }
                }
                let deadline = Instant::now() + ESTIMATE_WAIT;
                loop {
                    if let Some(e) = self
                        .recent
                        .iter()
                        .rev()
                        .find(|e| e.header.seq == want && e.header.epoch == epoch)
                    {
                        return Some(*e);
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        self.missing_estimates += 1;
                        self.observer_lost = Some(want);
                        tracing::warn!(
                            step = seq,
                            "no Estimate({want}) within {:?}: stepping without the observer (the DOB fades out)",
                            ESTIMATE_WAIT
                        );
                        return None;
                    }
                    if let Some(e) = self.estimates.recv_timeout(left.min(POLL)) {
                        self.remember(e);
                    }
                }
            }
        }
    }

    fn remember(&mut self, e: Estimate) {
        if self.recent.len() == self.recent.capacity() {
            self.recent.pop_front();
        }
        self.recent.push_back(e);
    }

    fn serve(&mut self) -> Result<(), BusError> {
        for i in 0..self.queries.len() {
            while let Some(request) = self.queries[i].try_next() {
                match i {
                    0 => self.on_trajectory(&request)?,
                    1 => self.on_config(&request)?,
                    2 => request.reply(&self.status())?,
                    3 => request.reply(&self.stats())?,
                    _ => self.on_reset(&request)?,
                }
            }
        }
        Ok(())
    }

    fn on_trajectory(&mut self, request: &Request) -> Result<(), BusError> {
        let reply = match request.decode::<TrajectoryRequest>() {
            None => ack(
                false,
                "request: a TrajectoryRequest payload is required".into(),
            ),
            Some(Err(e)) => ack(false, format!("request: {e}")),
            Some(Ok(r)) => {
                let result = match r.command {
                    TrajectoryCommand::Circle(c) => {
                        self.controller.set_trajectory(Trajectory::Circle(c.into()))
                    }
                    TrajectoryCommand::Hold { position_m } => self
                        .controller
                        .set_trajectory(Trajectory::Hold { position_m }),
                    TrajectoryCommand::Stop => {
                        self.controller.stop();
                        Ok(())
                    }
                };
                match result {
                    Ok(()) => {
                        self.last_command = None;
                        ack(true, String::new())
                    }
                    Err(e) => ack(false, e.to_string()),
                }
            }
        };
        request.reply(&reply)?;
        // Lockstep: a plant waiting at step k starts moving at once.
        if reply.accepted && self.stepping == Stepping::Lockstep {
            if let Some(s) = self.pending.take() {
                self.on_sensors(s)?;
            }
        }
        Ok(())
    }

    fn on_config(&mut self, request: &Request) -> Result<(), BusError> {
        let outcome = match request.decode::<ConfigRequest>() {
            None => Ok(()),
            Some(Err(e)) => Err(format!("request: {e}")),
            Some(Ok(r)) => self.apply_config(&r),
        };
        let mode = self.controller.mode();
        let control = self.controller.control();
        let (accepted, reason) = match outcome {
            Ok(()) => (true, String::new()),
            Err(reason) => (false, reason),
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

    /// All or nothing: every field is checked before any changes.
    fn apply_config(&mut self, r: &ConfigRequest) -> Result<(), String> {
        let current = self.controller.mode();
        let mode = Mode {
            measurement: r.measurement.unwrap_or(current.measurement),
            dob: r.dob.unwrap_or(current.dob),
        };
        let kp = r.kp_per_s2.unwrap_or(self.controller.control().kp_per_s2);
        let kv = r.kv_per_s.unwrap_or(self.controller.control().kv_per_s);
        let mut trial = self.controller.clone();
        trial.set_mode(mode).map_err(|e| e.to_string())?;
        trial.set_gains(kp, kv).map_err(|e| e.to_string())?;
        self.controller = trial;
        Ok(())
    }

    fn on_reset(&mut self, request: &Request) -> Result<(), BusError> {
        let reply = match request.decode::<ResetRequest>() {
            Some(Err(e)) => ack(false, format!("request: {e}")),
            decoded => {
                let current = self.controller.mode();
                let r = decoded.and_then(Result::ok);
                let mode = Mode {
                    measurement: r.and_then(|r| r.measurement).unwrap_or(current.measurement),
                    dob: r.and_then(|r| r.dob).unwrap_or(current.dob),
                };
                match Controller::from_config(self.config, mode) {
                    Ok(c) => {
                        self.controller = c;
                        self.recent.clear();
                        self.estimate_age.clear();
                        self.observer_lost = None;
                        self.last_command = None;
                        self.pending = None;
                        self.last_seq = 0;
                        self.pinned = r.map(|r| r.header.epoch);
                        self.epoch = self.pinned;
                        ack(true, String::new())
                    }
                    Err(e) => ack(false, e.to_string()),
                }
            }
        };
        request.reply(&reply)
    }

    fn status(&self) -> ControllerStatus {
        let mode = self.controller.mode();
        let seq = self.pending.map_or(self.last_seq, |s| s.header.seq);
        ControllerStatus {
            header: Header::new(seq, 0).in_epoch(self.epoch.unwrap_or(0)),
            measurement: mode.measurement,
            dob: mode.dob,
            dob_weight: self.controller.dob_weight(),
            motion: self.controller.motion_state(seq),
            start_seq: self.controller.start_seq(),
            trajectory_time_s: self.controller.trajectory_time(seq).unwrap_or(0.0),
            trajectory_duration_s: self.controller.trajectory().map_or(0.0, |t| t.duration_s()),
        }
    }

    fn stats(&self) -> NodeStats {
        let (p50, p99, max) = self.compute.percentiles();
        let (age_p50, age_p99, age_max) = self.estimate_age.percentiles();
        let s = self.controller.stats();
        NodeStats {
            header: Header::new(self.last_seq, 0),
            node: "controller".into(),
            stepping: self.stepping.name().into(),
            uptime_s: self.rate.uptime_s(),
            steps: s.steps,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self.sensors.decode_errors() + self.estimates.decode_errors(),
            stale_samples: self.stale,
            overruns: 0,
            latency_p50_us: p50,
            latency_p99_us: p99,
            latency_max_us: max,
            counters: vec![
                ("saturated".into(), s.saturated),
                ("faults".into(), s.faults),
                ("estimates_fresh".into(), s.estimates_fresh),
                ("estimates_stale".into(), s.estimates_stale),
                ("estimates_missing".into(), self.missing_estimates),
                ("estimate_age_p50_us".into(), age_p50.round() as u64),
                ("estimate_age_p99_us".into(), age_p99.round() as u64),
                ("estimate_age_max_us".into(), age_max.round() as u64),
            ],
        }
    }
}

fn ack(accepted: bool, reason: String) -> Ack {
    Ack {
        header: Header::new(0, 0),
        accepted,
        reason,
    }
}
