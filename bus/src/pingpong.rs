//! Zenoh's own round trip, measured with the nodes' settings: the floor of `pantograph bench`.
//!
//! [`pong`] answers every ping with a reply of a fixed size, on zenoh's receive thread (as
//! zenoh's own `z_pong` does, and as the controller answers Sensors(k)); [`ping`] publishes a
//! request, waits for its reply on a FIFO subscriber and times the round trip, one at a time,
//! as the lockstep plant does (Sensors(k) out, Command(k) back, as `z_ping`). Both ends use
//! the publisher QoS of the nodes ([`StreamQos::Control`]), so the only difference from a
//! lockstep step is what the stack itself adds: codecs, the step computations, the observer
//! and the bookkeeping.
//!
//! A request carries its sequence number in its first 8 bytes (little endian); a reply echoes
//! it. Sequence `u64::MAX` asks the pong to stop.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::bytes::Encoding;
use zenoh::Wait;

use crate::{Bus, BusError, StreamQos};
use panto_runtime::meters::LatencyHistogram;
use panto_runtime::signals::is_set;

const STOP: u64 = u64::MAX;
const POLL: Duration = Duration::from_millis(50);
/// Longest wait for one reply before the request counts as lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);

pub fn ping_key(tag: &str) -> String {
    format!("panto-bench/{tag}/ping")
}

pub fn pong_key(tag: &str) -> String {
    format!("panto-bench/{tag}/pong")
}

/// What [`ping`] does.
#[derive(Debug, Clone)]
pub struct PingOptions {
    /// Keys are `panto-bench/<tag>/ping` and `.../pong`.
    pub tag: String,
    /// Request size in bytes (at least 8): the size of an encoded Sensors sample.
    pub request_bytes: usize,
    /// Reply size the pong was started with (at least 8): an encoded Command.
    pub reply_bytes: usize,
    /// Round trips before the measurement (connections, caches, CPU frequency).
    pub warmup: Duration,
    /// Length of the measurement.
    pub duration: Duration,
    /// How long to wait for the pong to answer at all.
    pub connect_timeout: Duration,
}

/// The measured round trips.
#[derive(Debug, Clone)]
pub struct RoundTrips {
    pub count: u64,
    pub elapsed: Duration,
    /// Requests whose reply did not come within a second (re-sent with a new number).
    pub lost: u64,
    pub rtt: LatencyHistogram,
}

impl RoundTrips {
    pub fn per_second(&self) -> f64 {
        let s = self.elapsed.as_secs_f64();
        if s > 0.0 {
            self.count as f64 / s
        } else {
            0.0
        }
    }
}

fn payload(seq: u64, len: usize) -> Vec<u8> {
    let mut p = vec![0u8; len.max(8)];
    p[..8].copy_from_slice(&seq.to_le_bytes());
    p
}

fn seq_of(bytes: &[u8]) -> Option<u64> {
    let head: [u8; 8] = bytes.get(..8)?.try_into().ok()?;
    Some(u64::from_le_bytes(head))
}

/// Echoes pings with `reply_bytes`-long replies, from the subscriber's callback, until a
/// stop request or `shutdown`; returns how many it answered.
pub fn pong(
    bus: &Bus,
    tag: &str,
    reply_bytes: usize,
    shutdown: &AtomicBool,
) -> Result<u64, BusError> {
    let replies =
        bus.declare_publisher(&pong_key(tag), StreamQos::Control, Encoding::ZENOH_BYTES)?;
    let answered = Arc::new(AtomicU64::new(0));
    let (stop, stopped) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
    let _requests = {
        let answered = Arc::clone(&answered);
        bus.session
            .declare_subscriber(ping_key(tag))
            .callback(move |sample| match seq_of(&sample.payload().to_bytes()) {
                Some(STOP) => {
                    let _ = stop.try_send(Ok(()));
                }
                Some(seq) => match replies.put(payload(seq, reply_bytes)).wait() {
                    Ok(()) => {
                        answered.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => {
                        let _ = stop.try_send(Err(e.to_string()));
                    }
                },
                None => {}
            })
            .wait()
            .map_err(crate::zenoh_err(format!(
                "declare subscriber {}",
                ping_key(tag)
            )))?
    };
    while !is_set(shutdown) {
        match stopped.recv_timeout(POLL) {
            Ok(Ok(())) => break,
            Ok(Err(reason)) => {
                return Err(BusError::Zenoh {
                    what: format!("put {}", pong_key(tag)),
                    reason,
                })
            }
            Err(_) => {}
        }
    }
    Ok(answered.load(Ordering::Relaxed))
}

/// Round trips to a running [`pong`], one at a time; then asks it to stop.
pub fn ping(bus: &Bus, options: &PingOptions) -> Result<RoundTrips, BusError> {
    let replies = bus.declare_fifo(&pong_key(&options.tag), 64)?;
    let requests = bus.declare_publisher(
        &ping_key(&options.tag),
        StreamQos::Control,
        Encoding::ZENOH_BYTES,
    )?;
    let put_err = |e: zenoh::Error| BusError::Zenoh {
        what: format!("put {}", ping_key(&options.tag)),
        reason: e.to_string(),
    };
    let mut seq = 0u64;
    // One round trip: Some(rtt) when the reply came.
    let mut round_trip = |timeout: Duration| -> Result<Option<Duration>, BusError> {
        seq += 1;
        let sent = Instant::now();
        requests
            .put(payload(seq, options.request_bytes))
            .wait()
            .map_err(put_err)?;
        let deadline = sent + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match replies.recv_timeout(left) {
                Ok(Some(sample)) if seq_of(&sample.payload().to_bytes()) == Some(seq) => {
                    return Ok(Some(sent.elapsed()))
                }
                // A reply to an earlier, timed-out request.
                Ok(Some(_)) => {}
                _ => return Ok(None),
            }
        }
    };
    // Until the pong is reachable (discovery, connection set-up).
    let connect_deadline = Instant::now() + options.connect_timeout;
    while round_trip(Duration::from_millis(100))?.is_none() {
        if Instant::now() >= connect_deadline {
            return Err(BusError::Zenoh {
                what: format!("ping {}", ping_key(&options.tag)),
                reason: format!("no pong within {:?}", options.connect_timeout),
            });
        }
    }
    let warm_end = Instant::now() + options.warmup;
    while Instant::now() < warm_end {
        round_trip(REPLY_TIMEOUT)?;
    }
    let mut rtt = LatencyHistogram::new();
    let mut lost = 0;
    let start = Instant::now();
    while start.elapsed() < options.duration {
        match round_trip(REPLY_TIMEOUT)? {
            Some(d) => rtt.push(d),
            None => lost += 1,
        }
    }
    let elapsed = start.elapsed();
    requests
        .put(payload(STOP, options.request_bytes))
        .wait()
        .map_err(put_err)?;
    Ok(RoundTrips {
        count: rtt.count(),
        elapsed,
        lost,
        rtt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_carry_their_number() {
        let p = payload(42, 3);
        assert_eq!(p.len(), 8);
        assert_eq!(seq_of(&p), Some(42));
        assert_eq!(seq_of(&payload(7, 60)), Some(7));
        assert_eq!(seq_of(&[1, 2, 3]), None);
    }
}
