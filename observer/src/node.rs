//! The observer node: the [`ObserverIntake`] on the bus.
//!
//! Takes Sensors(k), publishes Estimate(k), serves the newest estimate as a queryable
//! (postcard, or JSON with `format=json`), `stats` and `reset`, and holds a liveliness token.
//! Which samples are stepped on is the intake's decision. Each is stepped on zenoh's receive
//! thread as it is read ([`Bus::subscribe_inline`]); the node's thread serves the requests.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use panto_bus::node::Shared;
use panto_bus::{Bus, BusError, Publisher, Request, Requests, StreamCounters, StreamQos};
use panto_model::Config;
use panto_protocol::Stepping;
use panto_protocol::{
    keys, Ack, Estimate, Header, Node, NodeCounters, NodeStats, ObserverCounters, ResetRequest,
    Sensors,
};
use panto_runtime::meters::{injected_counters, RateMeter};
use panto_runtime::signals::is_set;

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
    let node = Shared::new(ObserverNode {
        stepping,
        sensors: None,
        estimates: bus.publisher::<Estimate>(&keys::estimate(robot), StreamQos::Control)?,
        intake: ObserverIntake::new(config),
        rate: RateMeter::new(),
    });
    // The program applied them before its session opened; a library caller gets them here.
    apply_realtime(config);
    // Each sample is stepped where it is read, on zenoh's receive thread: Estimate(k) leaves
    // with no hand-off to a thread of ours. The intake drops what is late or of another run (in
    // realtime too: with no queue, the newest sample is the one just read).
    let sensors = bus.subscribe_inline(
        &keys::sensors(robot),
        node.step_with(ObserverNode::on_sensors),
    )?;
    node.lock().sensors = Some(sensors.counters());
    let mut requests = bus.requests(&[
        (Service::Estimate, keys::estimate(robot)),
        (Service::Stats, keys::stats(robot, Node::Observer)),
        (Service::Reset, keys::reset(robot, Node::Observer)),
    ])?;
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, Node::Observer))?;
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "observer up");
    while !is_set(shutdown) {
        let request = requests.next_timeout(POLL);
        if let Some(e) = node.take_failure() {
            return Err(e);
        }
        let mut n = node.lock();
        if let Some((service, request)) = request {
            n.serve(service, &request, &mut requests)?;
        }
    }
    drop(sensors);
    let samples = node.lock().intake.observer().stats().samples;
    tracing::info!(samples, "observer stopping");
    Ok(())
}

/// What the observer answers, each on its own key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Service {
    Estimate,
    Stats,
    Reset,
}

struct ObserverNode {
    stepping: Stepping,
    sensors: Option<StreamCounters<Sensors>>,
    estimates: Publisher<Estimate>,
    intake: ObserverIntake,
    rate: RateMeter,
}

impl ObserverNode {
    fn on_sensors(&mut self, s: Sensors) -> Result<(), BusError> {
        match self.intake.admit(s) {
            Intake::Step(s) => {
                let estimate = self.intake.step(&s);
                self.rate.tick();
                self.estimates.put(&estimate)
            }
            Intake::Republish(e) => self.estimates.put(&e),
            Intake::Drop => Ok(()),
        }
    }

    fn serve(
        &mut self,
        service: Service,
        request: &Request,
        requests: &mut Requests<Service>,
    ) -> Result<(), BusError> {
        match service {
            Service::Estimate => match self.intake.latest() {
                Some(e) => request.reply(e),
                None => request.reply_error("no estimate yet: no sensor sample received"),
            },
            Service::Stats => request.reply(&self.stats(requests.bad_requests())),
            // A reset acts only on a query of its own key carrying a `ResetRequest`: a
            // wildcard or empty query (a user looking around) is refused.
            Service::Reset => {
                let outcome = requests
                    .command::<ResetRequest>(request)
                    .map(|r| self.intake.reset(Some(r.header.epoch)));
                request.reply(&Ack::of(Header::new(0, 0), outcome))
            }
        }
    }

    fn stats(&self, bad_requests: u64) -> NodeStats {
        let o = self.intake.observer().stats();
        let order = self.intake.order();
        NodeStats {
            header: Header::new(order.newest().map_or(0, |(_, seq)| seq), 0),
            node: Node::Observer,
            stepping: self.stepping,
            uptime_s: self.rate.uptime_s(),
            steps: o.samples,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self
                .sensors
                .as_ref()
                .map_or(0, StreamCounters::decode_errors),
            stale_samples: self.intake.stale,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            bad_requests,
            realtime: panto_runtime::realtime::applied(),
            injected: injected_counters(&[self
                .sensors
                .as_ref()
                .and_then(StreamCounters::injected)]),
            counters: NodeCounters::Observer(ObserverCounters {
                skipped: o.skipped,
                rejected: o.rejected,
                resets: o.resets,
                sensors_lost: order.lost,
                sensors_late: order.late,
                invalid_readings: o.invalid_readings,
            }),
        }
    }
}

/// The `[realtime]` options of this node, once per process (see [`panto_runtime::realtime`]):
/// called from the loop's thread before the session opens, they hold for zenoh's threads too.
pub fn apply_realtime(config: &Config) -> panto_protocol::RealtimeApplied {
    let rt = &config.realtime;
    panto_runtime::realtime::apply(
        &panto_runtime::realtime::RealtimeRequest::new(
            rt.fifo_priority,
            rt.lock_memory,
            rt.observer_cpus.cpus(),
        )
        .idle(rt.observer_idle),
    )
}
