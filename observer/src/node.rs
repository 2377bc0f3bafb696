//! The observer node: the [`Observer`] on the bus.
//!
//! Takes Sensors(k), publishes Estimate(k), serves the newest estimate as a queryable
//! (postcard, or JSON with `format=json`), `stats` and `reset`, and holds a liveliness token.
//! Sensors go through a [`StreamOrder`]: a late (reordered) sample is never used, losses and
//! late arrivals are counted. A sample of another run that no reset announced (a restarted
//! plant) restarts the observer; late samples of runs left behind are dropped.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use panto_bus::node::{injected_counters, is_set, RateMeter, Stepping};
use panto_bus::{Bus, BusError, StreamQos, Subscriber};
use panto_model::Config;
use panto_protocol::{
    keys, Ack, Arrival, Estimate, Header, NodeStats, ResetRequest, Run, Runs, Sensors, StreamOrder,
};

use crate::Observer;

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
        config,
        stepping,
        sensors: bus.subscriber::<Sensors>(&keys::sensors(robot), 64)?,
        estimates: bus.publisher::<Estimate>(&keys::estimate(robot), StreamQos::Control)?,
        estimate_q: bus.queryable(&keys::estimate(robot))?,
        stats_q: bus.queryable(&keys::stats(robot, "observer"))?,
        reset_q: bus.queryable(&keys::reset(robot, "observer"))?,
        observer: Observer::from_config(config),
        latest: None,
        runs: Runs::default(),
        order: StreamOrder::new(),
        stale: 0,
        rate: RateMeter::new(),
    };
    // Alive once every queryable is declared: a client that saw the token gets answers.
    let _token = bus.liveliness_token(&keys::alive(robot, "observer"))?;
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "observer up");
    while !is_set(shutdown) {
        node.serve()?;
        let sample = match stepping {
            Stepping::Lockstep => match node.sensors.recv_timeout(POLL) {
                Some(s) => node.admit(s)?,
                None => None,
            },
            Stepping::Realtime => {
                let mut newest = None;
                while let Some(s) = node.sensors.try_recv() {
                    if let Some(s) = node.admit(s)? {
                        if newest.replace(s).is_some() {
                            node.stale += 1;
                        }
                    }
                }
                match newest {
                    Some(s) => Some(s),
                    None => match node.sensors.recv_timeout(POLL) {
                        Some(s) => node.admit(s)?,
                        None => None,
                    },
                }
            }
        };
        if let Some(s) = sample {
            let estimate = node.observer.step(&s);
            node.rate.tick();
            node.estimates.put(&estimate)?;
            node.latest = Some(estimate);
        }
    }
    tracing::info!(samples = node.observer.stats().samples, "observer stopping");
    Ok(())
}

struct ObserverNode<'a> {
    config: &'a Config,
    stepping: Stepping,
    sensors: Subscriber<Sensors>,
    estimates: panto_bus::Publisher<Estimate>,
    estimate_q: panto_bus::Queryable,
    stats_q: panto_bus::Queryable,
    reset_q: panto_bus::Queryable,
    observer: Observer,
    latest: Option<Estimate>,
    runs: Runs,
    order: StreamOrder,
    stale: u64,
    rate: RateMeter,
}

impl ObserverNode<'_> {
    /// The sample to step on, if it is the next of a followed run. The plant republishes
    /// Sensors(k) while it waits: so does the observer its Estimate(k), for a controller that
    /// joined after the first one.
    fn admit(&mut self, s: Sensors) -> Result<Option<Sensors>, BusError> {
        let run = self.runs.follow(s.header.epoch);
        if run == Run::NotFollowed {
            self.stale += 1;
            return Ok(None);
        }
        if let Run::Started { .. } = run {
            // A new run (the plant was reset or restarted): start afresh.
            self.observer.reset();
            self.order.forget();
            self.latest = None;
        }
        Ok(match self.order.arrive(&s.header) {
            Arrival::Late => None,
            Arrival::Repeat => {
                if let Some(e) = self.latest.filter(|e| e.header.seq == s.header.seq) {
                    self.estimates.put(&e)?;
                }
                None
            }
            Arrival::NewRun | Arrival::Next { .. } => Some(s),
        })
    }

    fn serve(&mut self) -> Result<(), BusError> {
        while let Some(request) = self.estimate_q.try_next() {
            match &self.latest {
                Some(e) => request.reply(e)?,
                None => request.reply_error("no estimate yet: no sensor sample received")?,
            }
        }
        while let Some(request) = self.stats_q.try_next() {
            request.reply(&self.stats())?;
        }
        while let Some(request) = self.reset_q.try_next() {
            let ack = match self.reset_q.decode::<ResetRequest>(&request) {
                Some(Err(e)) => Ack {
                    header: Header::new(0, 0),
                    accepted: false,
                    reason: format!("request: {e}"),
                },
                decoded => {
                    self.observer = Observer::from_config(self.config);
                    self.latest = None;
                    self.order.forget();
                    self.runs
                        .reset(decoded.and_then(Result::ok).map(|r| r.header.epoch));
                    Ack {
                        header: Header::new(0, 0),
                        accepted: true,
                        reason: String::new(),
                    }
                }
            };
            request.reply(&ack)?;
        }
        Ok(())
    }

    fn stats(&self) -> NodeStats {
        let o = self.observer.stats();
        let bad_requests = self.reset_q.bad_requests();
        NodeStats {
            header: Header::new(self.order.newest().map_or(0, |(_, seq)| seq), 0),
            node: "observer".into(),
            stepping: self.stepping.name().into(),
            uptime_s: self.rate.uptime_s(),
            steps: o.samples,
            step_rate_hz: self.rate.rate_hz(),
            decode_errors: self.sensors.decode_errors(),
            stale_samples: self.stale,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            counters: [
                ("skipped".into(), o.skipped),
                ("rejected".into(), o.rejected),
                ("resets".into(), o.resets),
                ("sensors_lost".into(), self.order.lost),
                ("sensors_late".into(), self.order.late),
                ("bad_requests".into(), bad_requests),
            ]
            .into_iter()
            .chain(injected_counters(&[self.sensors.injected()]))
            .collect(),
        }
    }
}
