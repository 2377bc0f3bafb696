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
//! - [`inject`]: sample loss and reordering on receive, for fault tests;
//! - [`node`]: a node program's session from its flags, and its state shared with the receive
//!   callbacks.
//!
//! The flags, signals, logging, meters and epochs are the node runtime's (`panto_runtime`).
//!
//! Everything here is synchronous (`zenoh::Wait`): each node is one loop that owns its state.

pub mod inject;
pub mod liveliness;
pub mod node;
pub mod pingpong;
pub mod pubsub;
pub mod query;
pub mod session;

pub use liveliness::{LivelinessToken, LivelinessWatch};
pub use pubsub::{
    EncodingProbe, InlineSubscriber, Publisher, RawSample, RawSubscriber, StreamCounters,
    StreamQos, Subscriber, Waited,
};
pub use query::{Answer, Format, NotTaken, Queryable, RawReply, ReplyError, Request, Requests};
pub use session::{
    check_config_file, check_endpoint, check_network_endpoint, Bus, BusOptions, TlsIdentity,
};

/// The Zenoh encoding a payload of `M` declares: postcard as `application/octet-stream` with
/// the schema [`panto_protocol::schema_name`] (`Sensors;protocol=7`); JSON as plain
/// `application/json`, which zenohd's REST plugin embeds as JSON only without a schema.
pub fn encoding<M: panto_protocol::Message>(format: Format) -> zenoh::bytes::Encoding {
    match format {
        Format::Postcard => zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM
            .with_schema(panto_protocol::schema_name::<M>()),
        Format::Json => zenoh::bytes::Encoding::APPLICATION_JSON,
    }
}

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

#[cfg(test)]
mod tests {
    #[test]
    fn postcard_payloads_name_their_message_and_version() {
        use super::{encoding, Format};
        use panto_protocol::{NodeStats, Sensors};
        assert_eq!(
            encoding::<Sensors>(Format::Postcard).to_string(),
            "application/octet-stream;Sensors;protocol=7"
        );
        assert_eq!(
            encoding::<NodeStats>(Format::Postcard).to_string(),
            "application/octet-stream;NodeStats;protocol=7"
        );
        assert_eq!(
            encoding::<NodeStats>(Format::Json),
            zenoh::bytes::Encoding::APPLICATION_JSON
        );
    }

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
}
