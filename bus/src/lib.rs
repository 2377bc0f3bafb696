//! The only crate of the stack that touches zenoh.
//!
//! # Layout
//! - [`session`]: [`BusOptions`] / [`Bus::open`], a session from a JSON5 file or from flags
//!   (peer mode, explicit endpoints, multicast scouting off unless the file turns it on), and
//!   the checks of endpoints and configuration files;
//! - [`pubsub`]: [`Publisher`] / [`Subscriber`], typed, postcard-encoded streams with
//!   per-stream QoS; subscribers have bounded queues, count and drop malformed samples with a
//!   rate-limited warning, and offer the lockstep helper [`Subscriber::wait_for`]; raw callback
//!   subscribers for recorders;
//! - [`query`]: [`Queryable`] / [`Request`], polled from the node's own loop (never answered
//!   inside a zenoh callback), replying postcard or, with `format=json`, JSON; [`Bus::get`]
//!   for clients;
//! - [`liveliness`]: tokens, queries and watches;
//! - [`realtime`]: SCHED_FIFO, CPU affinity and locked memory for a node, each applied when
//!   permitted and reported otherwise;
//! - [`inject::Faults`]: sample loss and reordering on receive, for fault tests.
//!
//! Everything here is synchronous (`zenoh::Wait`): each node is one loop that owns its state.

pub mod inject;
pub mod liveliness;
pub mod node;
pub mod pingpong;
pub mod process;
pub mod pubsub;
pub mod query;
pub mod realtime;
pub mod session;

use std::time::{Duration, Instant};

pub use liveliness::{LivelinessToken, LivelinessWatch};
pub use pubsub::{
    InlineSubscriber, Publisher, RawSample, RawSubscriber, StreamCounters, StreamQos, Subscriber,
    Waited,
};
pub use query::{Answer, Format, NotTaken, Queryable, RawReply, Request, Requests};
pub use session::{
    check_config_file, check_endpoint, check_network_endpoint, Bus, BusOptions, TlsIdentity,
};

/// A bus error, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config {what}: {reason}")]
    Config { what: String, reason: String },
    #[error("zenoh {what}: {reason}")]
    Zenoh { what: String, reason: String },
}

pub(crate) fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
    let what = what.into();
    move |e| BusError::Zenoh {
        what,
        reason: without_source_location(&e.to_string()),
    }
}

/// Zenoh's error text without the source file it was raised in (`... at /root/.cargo/.../
/// orchestrator.rs:447.`): users read these lines.
fn without_source_location(reason: &str) -> String {
    match reason.rfind(" at ") {
        Some(i) if reason[i..].contains(".rs:") => reason[..i].trim_end().to_string(),
        _ => reason.to_string(),
    }
}

/// At most one warning per interval, with the count of what was suppressed.
#[derive(Debug)]
pub struct RateLimit {
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimit {
    const INTERVAL: Duration = Duration::from_secs(5);

    pub fn new() -> Self {
        RateLimit {
            last: None,
            suppressed: 0,
        }
    }

    /// Returns Some(suppressed count) when a warning may be logged now.
    pub fn allow(&mut self) -> Option<u64> {
        let now = Instant::now();
        if self
            .last
            .is_none_or(|t| now.duration_since(t) >= Self::INTERVAL)
        {
            self.last = Some(now);
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed += 1;
            None
        }
    }
}

impl Default for RateLimit {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_errors_lose_their_source_location() {
        assert_eq!(
            without_source_location(
                "Unable to connect to any of [tcp/127.0.0.1:1]! at /root/.cargo/registry/src/x/zenoh-1.10.2/src/net/runtime/orchestrator.rs:447."
            ),
            "Unable to connect to any of [tcp/127.0.0.1:1]!"
        );
        assert_eq!(without_source_location("look at me"), "look at me");
    }

    #[test]
    fn rate_limit_allows_one_per_interval() {
        let mut r = RateLimit::new();
        assert_eq!(r.allow(), Some(0));
        assert_eq!(r.allow(), None);
        assert_eq!(r.allow(), None);
        r.last = Some(Instant::now() - RateLimit::INTERVAL);
        assert_eq!(r.allow(), Some(2));
    }
}
