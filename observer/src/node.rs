//! The observer node: the [`Observer`] on the bus.
//!
//! Takes Sensors(k), publishes Estimate(k), serves the newest estimate as a queryable
//! (postcard, or JSON with `format=json`), `stats` and `reset`, and holds a liveliness token.
//! A sample older than or equal to the last one is stale and never used; a plant that restarts
//! at step 0 restarts the observer with it.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use panto_bus::node::{is_set, RateMeter, Stepping};
use panto_bus::{Bus, BusError, StreamQos};
use panto_model::Config;
use panto_protocol::{keys, Ack, Estimate, Header, NodeStats, ResetRequest, Sensors};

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
    let _token = bus.liveliness_token(&keys::alive(robot, "observer"))?;
    let mut sensors = bus.subscriber::<Sensors>(&keys::sensors(robot), 64)?;
    let estimates = bus.publisher::<Estimate>(&keys::estimate(robot), StreamQos::Control)?;
    let estimate_q = bus.queryable(&keys::estimate(robot))?;
    let stats_q = bus.queryable(&keys::stats(robot, "observer"))?;
    let reset_q = bus.queryable(&keys::reset(robot, "observer"))?;
    let mut observer = Observer::from_config(config);
    let mut latest: Option<Estimate> = None;
    let mut last_seq: Option<u64> = None;
    // The run being observed, and the one a reset pinned (samples of other runs are stale).
    let mut epoch: Option<u32> = None;
    let mut pinned: Option<u32> = None;
    let mut stale = 0u64;
    let mut rate = RateMeter::new();
    tracing::info!(robot, stepping = stepping.name(), zid = %bus.id(), "observer up");
    while !is_set(shutdown) {
        while let Some(request) = estimate_q.try_next() {
            match &latest {
                Some(e) => request.reply(e)?,
                None => request.reply_error("no estimate yet: no sensor sample received")?,
            }
        }
        while let Some(request) = stats_q.try_next() {
            let o = observer.stats();
            let stats = NodeStats {
                header: Header::new(last_seq.unwrap_or(0), 0),
                node: "observer".into(),
                stepping: stepping.name().into(),
                uptime_s: rate.uptime_s(),
                steps: o.samples,
                step_rate_hz: rate.rate_hz(),
                decode_errors: sensors.decode_errors(),
                stale_samples: stale,
                overruns: 0,
                latency_p50_us: 0.0,
                latency_p99_us: 0.0,
                latency_max_us: 0.0,
                counters: vec![
                    ("skipped".into(), o.skipped),
                    ("rejected".into(), o.rejected),
                    ("resets".into(), o.resets),
                ],
            };
            request.reply(&stats)?;
        }
        while let Some(request) = reset_q.try_next() {
            let ack = match request.decode::<ResetRequest>() {
                Some(Err(e)) => Ack {
                    header: Header::new(0, 0),
                    accepted: false,
                    reason: format!("request: {e}"),
                },
                decoded => {
                    observer = Observer::from_config(config);
                    latest = None;
                    last_seq = None;
                    pinned = decoded.and_then(Result::ok).map(|r| r.header.epoch);
                    epoch = pinned;
                    Ack {
                        header: Header::new(0, 0),
                        accepted: true,
                        reason: String::new(),
                    }
                }
            };
            request.reply(&ack)?;
        }
        let sample = match stepping {
            Stepping::Lockstep => sensors.recv_timeout(POLL),
            Stepping::Realtime => match sensors.latest() {
                (Some(s), skipped) => {
                    stale += skipped;
                    Some(s)
                }
                (None, _) => sensors.recv_timeout(POLL),
            },
        };
        let Some(s) = sample else { continue };
        let seq = s.header.seq;
        if pinned.is_some_and(|e| e != s.header.epoch) {
            stale += 1;
            continue;
        }
        if epoch != Some(s.header.epoch) {
            // A new run (the plant was reset or restarted): start afresh.
            observer.reset();
            last_seq = None;
            epoch = Some(s.header.epoch);
        }
        match last_seq {
            // The plant restarted: so does the observer.
            Some(last) if seq == 0 && last > 0 => observer.reset(),
            // The plant republishes Sensors(k) while it waits: so does the observer its
            // Estimate(k), for a controller that joined after the first one.
            Some(last) if seq == last => {
                if let Some(e) = latest.filter(|e| e.header.seq == seq) {
                    estimates.put(&e)?;
                }
                continue;
            }
            Some(last) if seq < last => {
                stale += 1;
                continue;
            }
            _ => {}
        }
        last_seq = Some(seq);
        let estimate = observer.step(&s);
        rate.tick();
        estimates.put(&estimate)?;
        latest = Some(estimate);
    }
    tracing::info!(samples = observer.stats().samples, "observer stopping");
    Ok(())
}
