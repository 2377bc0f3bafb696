//! The observer node: the [`ObserverIntake`] on the bus.
//!
//! Takes Sensors(k), publishes Estimate(k), serves the newest estimate as a queryable
//! (postcard, or JSON with `format=json`), `stats` and `reset`, and holds a liveliness token.
//! Which samples are stepped on is the intake's decision; this loop only moves bytes.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use panto_bus::node::{injected_counters, is_set, RateMeter, Stepping};
use panto_bus::{Bus, BusError, Publisher, Queryable, StreamQos, Subscriber};
use panto_model::Config;
use panto_protocol::{
    keys, Ack, Estimate, Header, Node, NodeCounters, NodeStats, ObserverCounters, RequestError,
    ResetRequest, Sensors,
};

use crate::intake::{Intake, ObserverIntake};

const POLL: Duration = Duration::from_millis(20);

/// Runs until `shutdown` is raised.
pub fn run(
    bus: &Bus,
    config: &Config,
    robot: &str,
    stepping: Stepping,
    shutdown: &AtomicBool,
) -> Result<(), BusError> {
    let mut node = ObserverNode {
        stepping,
        sensors: bus.subscriber::<Sensors>(&keys::sensors(robot), 64)?,
        estimates: bus.publisher::<Estimate>(&keys::estimate(robot), StreamQos::Control)?,
        estimate_q: bus.queryable(&keys::estimate(robot))?,
        stats_q: bus.queryable(&keys::stats(robot, Node::Observer))?,
        reset_q: bus.queryable(&keys::reset(robot, Node::Observer))?,
        intake: ObserverIntake::new(config),
        rate: RateMeter::new(),
    };
    // The program applied them before its session opened; a library caller gets them here.
    apply_realtime(config);
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, Node::Observer))?;
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "observer up");
    while !is_set(shutdown) {
        node.serve()?;
        let next = match stepping {
            Stepping::Lockstep => node
                .sensors
                .recv_timeout(POLL)
                .map(|s| node.intake.admit(s)),
            Stepping::Realtime => {
                let queued: Vec<Sensors> = std::iter::from_fn(|| node.sensors.try_recv()).collect();
                match node.intake.newest(queued) {
                    Some(s) => Some(Intake::Step(s)),
                    None => node
                        .sensors
                        .recv_timeout(POLL)
                        .map(|s| node.intake.admit(s)),
                }
            }
        };
        let Some(next) = next else { continue };
        match next {
            Intake::Step(s) => {
                let estimate = node.intake.step(&s);
                node.rate.tick();
                node.estimates.put(&estimate)?;
            }
            Intake::Republish(e) => node.estimates.put(&e)?,
            Intake::Drop => {}
        }
    }
    let samples = node.intake.observer().stats().samples;
    tracing::info!(samples, "observer stopping");
    Ok(())
}

struct ObserverNode {
    stepping: Stepping,
    sensors: Subscriber<Sensors>,
    estimates: Publisher<Estimate>,
    estimate_q: Queryable,
    stats_q: Queryable,
    reset_q: Queryable,
    intake: ObserverIntake,
    rate: RateMeter,
}

impl ObserverNode {
    fn serve(&mut self) -> Result<(), BusError> {
        while let Some(request) = self.estimate_q.try_next() {
            match self.intake.latest() {
                Some(e) => request.reply(e)?,
                None => request.reply_error("no estimate yet: no sensor sample received")?,
            }
        }
        while let Some(request) = self.stats_q.try_next() {
            request.reply(&self.stats())?;
        }
        while let Some(request) = self.reset_q.try_next() {
            let outcome = match self.reset_q.decode::<ResetRequest>(&request) {
                Some(Err(e)) => Err(RequestError::request(e.to_string())),
                decoded => {
                    self.intake
                        .reset(decoded.and_then(Result::ok).map(|r| r.header.epoch));
                    Ok(())
                }
            };
            request.reply(&Ack::of(Header::new(0, 0), outcome))?;
        }
        Ok(())
    }

    fn stats(&self) -> NodeStats {
        let o = self.intake.observer().stats();
        let order = self.intake.order();
        NodeStats {
            header: Header::new(order.newest().map_or(0, |(_, seq)| seq), 0),
            node: Node::Observer,
            stepping: self.stepping,
            uptime_s: self.rate.uptime_s(),
            steps: o.samples,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self.sensors.decode_errors(),
            stale_samples: self.intake.stale,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            bad_requests: self.reset_q.bad_requests(),
            realtime: panto_bus::realtime::applied(),
            injected: injected_counters(&[self.sensors.injected()]),
            counters: NodeCounters::Observer(ObserverCounters {
                skipped: o.skipped,
                rejected: o.rejected,
                resets: o.resets,
                sensors_lost: order.lost,
                sensors_late: order.late,
            }),
        }
    }
}

/// The `[realtime]` options of this node, once per process (see [`panto_bus::realtime`]):
/// called from the loop's thread before the session opens, they hold for zenoh's threads too.
pub fn apply_realtime(config: &Config) -> panto_protocol::RealtimeApplied {
    let rt = &config.realtime;
    panto_bus::realtime::apply(&panto_bus::realtime::RealtimeRequest::new(
        rt.fifo_priority,
        rt.lock_memory,
        rt.observer_cpus.cpus(),
    ))
}
