//! The only crate of the stack that touches zenoh.
//!
//! # Layout
//! - [`BusOptions`] / [`Bus::open`]: a session from a JSON5 file or from flags (peer mode,
//!   explicit endpoints, multicast scouting off unless the file turns it on);
//! - [`Publisher`] / [`Subscriber`]: typed, postcard-encoded streams with per-stream QoS;
//!   subscribers have bounded queues, count and drop malformed samples with a rate-limited
//!   warning, and offer the lockstep helper [`Subscriber::wait_for`];
//! - [`Queryable`] / [`Request`]: polled from the node's own loop (never answered inside a zenoh
//!   callback), replying postcard or, with `format=json`, JSON;
//! - liveliness tokens, queries and watches; [`Bus::get`] for clients;
//! - [`inject::Faults`]: sample loss and reordering on receive, for fault tests.
//!
//! Everything here is synchronous (`zenoh::Wait`): each node is one loop that owns its state.

pub mod inject;
pub mod node;
pub mod pingpong;

use std::marker::PhantomData;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use panto_protocol::{decode, decode_json, encode, encode_json, DecodeError, Message};
use zenoh::handlers::FifoChannelHandler;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::sample::Sample;
use zenoh::Wait;

pub use zenoh::liveliness::LivelinessToken;

/// A bus error, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config {what}: {reason}")]
    Config { what: String, reason: String },
    #[error("zenoh {what}: {reason}")]
    Zenoh { what: String, reason: String },
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
    let what = what.into();
    move |e| BusError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

/// How to join the bus.
#[derive(Debug, Clone, Default)]
pub struct BusOptions {
    /// A zenoh JSON5 configuration file; flags below override it.
    pub config_file: Option<PathBuf>,
    /// `peer` (default), `client` or `router`.
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Loss and reordering injected on every subscriber of this session (fault tests only).
    pub faults: Option<inject::Faults>,
}

impl BusOptions {
    /// The zenoh configuration these options describe.
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        let cfg_err = |what: &str| {
            let what = what.to_string();
            move |e: zenoh::Error| BusError::Config {
                what,
                reason: e.to_string(),
            }
        };
        let mut config = match &self.config_file {
            Some(path) => {
                zenoh::Config::from_file(path).map_err(cfg_err(&path.display().to_string()))?
            }
            None => {
                let mut c = zenoh::Config::default();
                // Explicit endpoints only: no multicast discovery on the plant's network.
                c.insert_json5("scouting/multicast/enabled", "false")
                    .map_err(cfg_err("scouting/multicast/enabled"))?;
                c
            }
        };
        if let Some(mode) = &self.mode {
            if !matches!(mode.as_str(), "peer" | "client" | "router") {
                return Err(BusError::Config {
                    what: "mode".into(),
                    reason: format!("{mode:?} is not peer, client or router"),
                });
            }
            config
                .insert_json5("mode", &json_string(mode))
                .map_err(cfg_err("mode"))?;
        } else if self.config_file.is_none() {
            config
                .insert_json5("mode", "\"peer\"")
                .map_err(cfg_err("mode"))?;
        }
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json_list(&self.connect))
                .map_err(cfg_err("connect/endpoints"))?;
        }
        if !self.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &json_list(&self.listen))
                .map_err(cfg_err("listen/endpoints"))?;
        }
        Ok(config)
    }
}

/// Loads a Zenoh configuration file as a node would, without opening a session.
pub fn check_config_file(path: &std::path::Path) -> Result<(), BusError> {
    zenoh::Config::from_file(path)
        .map(|_| ())
        .map_err(|e| BusError::Config {
            what: path.display().to_string(),
            reason: e.to_string(),
        })
}

/// Protocols whose address is `host:port`.
const IP_PROTOCOLS: [&str; 5] = ["tcp", "udp", "tls", "quic", "ws"];

/// Checks an endpoint such as `tcp/10.0.0.1:7447`: Zenoh must parse it, and an IP protocol
/// needs a host and a numeric port. Returns the reason it is refused.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let parsed: zenoh::config::EndPoint = endpoint.parse().map_err(|e| format!("{e}"))?;
    let locator = parsed.to_locator();
    let protocol = locator.protocol().as_str().to_string();
    let address = locator.address().as_str().to_string();
    if !IP_PROTOCOLS.contains(&protocol.as_str()) {
        return if matches!(
            protocol.as_str(),
            "unixsock-stream" | "unixpipe" | "serial" | "vsock"
        ) {
            Ok(())
        } else {
            Err(format!("unknown protocol {protocol:?}"))
        };
    }
    let (host, port) = address
        .rsplit_once(':')
        .ok_or_else(|| format!("{address:?} has no :port"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(format!("{address:?} has no host"));
    }
    if port.parse::<u16>().is_err() {
        return Err(format!("port {port:?} is not a number in 0..=65535"));
    }
    Ok(())
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(
        items
            .iter()
            .map(|s| serde_json::Value::String(s.clone()))
            .collect(),
    )
    .to_string()
}

/// Quality of service of one stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamQos {
    /// Control samples (sensors, commands, estimates): real-time priority, express (no
    /// batching delay), blocking congestion control so that lockstep never loses a step.
    Control,
    /// Evaluation and recording (truth): lower priority, still lossless.
    Telemetry,
}

/// One zenoh session.
pub struct Bus {
    session: zenoh::Session,
    faults: Option<inject::Faults>,
}

impl Bus {
    pub fn open(options: &BusOptions) -> Result<Bus, BusError> {
        let config = options.to_config()?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zenoh_err("open session"))?;
        if let Some(f) = &options.faults {
            tracing::warn!(
                drop = f.drop,
                reorder = f.reorder,
                seed = f.seed,
                keys = f.keys.as_deref().unwrap_or("all"),
                "injecting sample loss and reordering on receive (fault test)"
            );
        }
        Ok(Bus {
            session,
            faults: options.faults.clone(),
        })
    }

    /// Zenoh id of this session (for logs).
    pub fn id(&self) -> String {
        self.session.zid().to_string()
    }

    pub fn publisher<M: Message>(
        &self,
        key: &str,
        qos: StreamQos,
    ) -> Result<Publisher<M>, BusError> {
        Ok(Publisher {
            inner: self.declare_publisher(key, qos)?,
            _m: PhantomData,
        })
    }

    /// The one place a stream's QoS becomes zenoh settings (typed publishers and the bench's
    /// ping-pong, so that the floor is measured with exactly the nodes' settings).
    fn declare_publisher(
        &self,
        key: &str,
        qos: StreamQos,
    ) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
        let builder = self.session.declare_publisher(key.to_string());
        let builder = match qos {
            StreamQos::Control => builder
                .priority(Priority::RealTime)
                .express(true)
                .congestion_control(CongestionControl::Block),
            StreamQos::Telemetry => builder
                .priority(Priority::Data)
                .congestion_control(CongestionControl::Block),
        };
        builder
            .wait()
            .map_err(zenoh_err(format!("declare publisher {key}")))
    }

    /// The FIFO subscriber behind [`Self::subscriber`] (and the bench's ping-pong).
    fn declare_fifo(
        &self,
        key: &str,
        depth: usize,
    ) -> Result<zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>, BusError> {
        self.session
            .declare_subscriber(key.to_string())
            .with(zenoh::handlers::FifoChannel::new(depth.max(1)))
            .wait()
            .map_err(zenoh_err(format!("declare subscriber {key}")))
    }

    /// A subscriber with a bounded FIFO of `depth` samples (the oldest are never dropped:
    /// when full, zenoh applies back-pressure).
    pub fn subscriber<M: Message>(
        &self,
        key: &str,
        depth: usize,
    ) -> Result<Subscriber<M>, BusError> {
        let inner = self.declare_fifo(key, depth)?;
        let inject = self
            .faults
            .as_ref()
            .filter(|f| f.applies_to(key))
            .map(|f| inject::Injector::new(f, key));
        Ok(Subscriber {
            inner,
            key: key.to_string(),
            decode_errors: 0,
            warn: RateLimit::new(),
            inject,
            _m: PhantomData,
        })
    }

    /// A subscriber that hands every sample, undecoded, to `on_sample` on zenoh's receive
    /// thread, so nothing queues in zenoh: `on_sample` must return at once (push into a queue
    /// of its own), or it pushes back on every publisher of `key_expr`. For recorders.
    pub fn subscribe_raw(
        &self,
        key_expr: &str,
        on_sample: impl Fn(RawSample) + Send + Sync + 'static,
    ) -> Result<RawSubscriber, BusError> {
        let inner = self
            .session
            .declare_subscriber(key_expr.to_string())
            .callback(move |sample| {
                on_sample(RawSample {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                })
            })
            .wait()
            .map_err(zenoh_err(format!("declare subscriber {key_expr}")))?;
        Ok(RawSubscriber { _inner: inner })
    }

    pub fn queryable(&self, key: &str) -> Result<Queryable, BusError> {
        let inner = self
            .session
            .declare_queryable(key.to_string())
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .map_err(zenoh_err(format!("declare queryable {key}")))?;
        Ok(Queryable {
            inner,
            key: key.to_string(),
            bad_requests: 0,
            warn: RateLimit::new(),
        })
    }

    /// Watches the liveliness tokens under `key_expr` (those alive now, then each change).
    pub fn liveliness_watch(&self, key_expr: &str) -> Result<LivelinessWatch, BusError> {
        let inner = self
            .session
            .liveliness()
            .declare_subscriber(key_expr.to_string())
            .history(true)
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .map_err(zenoh_err(format!("liveliness subscriber {key_expr}")))?;
        Ok(LivelinessWatch {
            inner,
            alive: std::collections::BTreeSet::new(),
        })
    }

    /// Announces this node until the token is dropped.
    pub fn liveliness_token(&self, key: &str) -> Result<LivelinessToken, BusError> {
        self.session
            .liveliness()
            .declare_token(key.to_string())
            .wait()
            .map_err(zenoh_err(format!("liveliness token {key}")))
    }

    /// Keys of the liveliness tokens alive under `key_expr`.
    pub fn alive(&self, key_expr: &str, timeout: Duration) -> Result<Vec<String>, BusError> {
        let replies = self
            .session
            .liveliness()
            .get(key_expr.to_string())
            .timeout(timeout)
            .wait()
            .map_err(zenoh_err(format!("liveliness get {key_expr}")))?;
        let mut keys = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                keys.push(sample.key_expr().to_string());
            }
        }
        keys.sort();
        keys.dedup();
        Ok(keys)
    }

    /// Queries `key` with an optional postcard request and decodes every postcard reply.
    /// Replies that fail to decode are returned as errors, one per reply.
    pub fn get<Req: Message, Rep: Message>(
        &self,
        key: &str,
        request: Option<&Req>,
        timeout: Duration,
    ) -> Result<Vec<Result<Rep, String>>, BusError> {
        let mut builder = self.session.get(key.to_string()).timeout(timeout);
        if let Some(req) = request {
            builder = builder.payload(encode(req));
        }
        let replies = builder.wait().map_err(zenoh_err(format!("get {key}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            out.push(match reply.result() {
                Ok(sample) => {
                    decode::<Rep>(&sample.payload().to_bytes()).map_err(|e| e.to_string())
                }
                Err(e) => Err(format!(
                    "error reply: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                )),
            });
        }
        Ok(out)
    }

    /// Queries `selector` (which may carry `?format=json`) and returns the raw reply payloads.
    pub fn get_raw(
        &self,
        selector: &str,
        payload: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<Vec<Result<Vec<u8>, String>>, BusError> {
        let mut builder = self.session.get(selector.to_string()).timeout(timeout);
        if let Some(p) = payload {
            builder = builder.payload(p);
        }
        let replies = builder
            .wait()
            .map_err(zenoh_err(format!("get {selector}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            out.push(match reply.result() {
                Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
            });
        }
        Ok(out)
    }

    /// Puts raw bytes on `key`, bypassing the codec (tools and fault tests: a node must
    /// survive whatever arrives).
    pub fn put_raw(&self, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
        self.session
            .put(key.to_string(), payload)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_err(format!("put {key}")))
    }

    /// Closes the session (liveliness tokens disappear at once for the others).
    pub fn close(self) -> Result<(), BusError> {
        self.session
            .close()
            .wait()
            .map_err(zenoh_err("close session"))
    }
}

/// The liveliness tokens alive under a key expression, kept up to date by [`Self::poll`].
pub struct LivelinessWatch {
    inner: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    alive: std::collections::BTreeSet<String>,
}

impl LivelinessWatch {
    /// Applies the changes queued since the last call; true when the set changed.
    pub fn poll(&mut self) -> bool {
        let mut changed = false;
        while let Ok(Some(sample)) = self.inner.try_recv() {
            let key = sample.key_expr().to_string();
            changed |= match sample.kind() {
                zenoh::sample::SampleKind::Put => self.alive.insert(key),
                zenoh::sample::SampleKind::Delete => self.alive.remove(&key),
            };
        }
        changed
    }

    /// Keys of the tokens alive, as of the last poll.
    pub fn alive(&self) -> &std::collections::BTreeSet<String> {
        &self.alive
    }
}

/// Typed publisher.
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    _m: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    pub fn put(&self, message: &M) -> Result<(), BusError> {
        self.inner
            .put(encode(message))
            .wait()
            .map_err(zenoh_err(format!("put {}", self.inner.key_expr())))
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

/// Typed subscriber with a bounded queue.
/// One sample as received: its key and undecoded payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    pub key: String,
    pub payload: Vec<u8>,
}

/// Undeclares its callback subscriber when dropped.
pub struct RawSubscriber {
    _inner: zenoh::pubsub::Subscriber<()>,
}

pub struct Subscriber<M> {
    inner: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    key: String,
    decode_errors: u64,
    warn: RateLimit,
    inject: Option<inject::Injector<M>>,
    _m: PhantomData<fn() -> M>,
}

/// What [`Subscriber::wait_for`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum Waited<M> {
    /// The message with the awaited step index.
    Found(M),
    /// A message from a later step: the awaited one was lost or the sender restarted.
    Ahead(M),
    TimedOut,
}

impl<M: Message> Subscriber<M> {
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors
    }

    /// Samples (dropped, held back and delivered late) by the fault injector, if any.
    pub fn injected(&self) -> Option<(u64, u64)> {
        self.inject.as_ref().map(|i| (i.dropped, i.reordered))
    }

    /// A message the fault injector held back, due now.
    fn held_back(&mut self) -> Option<M> {
        self.inject.as_mut().and_then(inject::Injector::take_ready)
    }

    fn decode_sample(&mut self, sample: &Sample) -> Option<M> {
        match decode::<M>(&sample.payload().to_bytes()) {
            Ok(m) => match self.inject.as_mut() {
                Some(inject) => inject.pass(m),
                None => Some(m),
            },
            Err(e) => {
                self.decode_errors += 1;
                if let Some(suppressed) = self.warn.allow() {
                    tracing::warn!(key = %self.key, errors = self.decode_errors, suppressed, "dropped a malformed sample: {e}");
                }
                None
            }
        }
    }

    /// The next well-formed message, if one is queued.
    pub fn try_recv(&mut self) -> Option<M> {
        if let Some(m) = self.held_back() {
            return Some(m);
        }
        while let Ok(Some(sample)) = self.inner.try_recv() {
            if let Some(m) = self.decode_sample(&sample) {
                return Some(m);
            }
        }
        None
    }

    /// The newest well-formed message queued, discarding older ones; with the number discarded.
    pub fn latest(&mut self) -> (Option<M>, u64) {
        let mut newest = None;
        let mut skipped = 0;
        while let Some(m) = self.try_recv() {
            if newest.replace(m).is_some() {
                skipped += 1;
            }
        }
        (newest, skipped)
    }

    /// The next well-formed message within `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<M> {
        if let Some(m) = self.held_back() {
            return Some(m);
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.inner.recv_timeout(left) {
                Ok(Some(sample)) => {
                    if let Some(m) = self.decode_sample(&sample) {
                        return Some(m);
                    }
                }
                _ => return None,
            }
            if Instant::now() >= deadline {
                return self.try_recv();
            }
        }
    }

    /// Lockstep helper: waits up to `timeout` for the message of step `seq` of run `epoch`,
    /// dropping older steps and other runs (`stale` counts them).
    pub fn wait_for(
        &mut self,
        epoch: u32,
        seq: u64,
        timeout: Duration,
        stale: &mut u64,
    ) -> Waited<M> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(m) = self.recv_timeout(left) else {
                return Waited::TimedOut;
            };
            if m.header().epoch != epoch {
                *stale += 1;
                continue;
            }
            let got = m.header().seq;
            if got == seq {
                return Waited::Found(m);
            }
            if got > seq {
                return Waited::Ahead(m);
            }
            *stale += 1;
        }
    }
}

/// A queryable polled from the node loop; it counts the requests that do not decode.
pub struct Queryable {
    inner: zenoh::query::Queryable<FifoChannelHandler<Query>>,
    key: String,
    bad_requests: u64,
    warn: RateLimit,
}

impl Queryable {
    /// Requests whose payload did not decode.
    pub fn bad_requests(&self) -> u64 {
        self.bad_requests
    }

    /// The request's payload (see [`Request::decode`]); one that does not decode is counted,
    /// with a rate-limited warning.
    pub fn decode<M: Message>(&mut self, request: &Request) -> Option<Result<M, DecodeError>> {
        let decoded = request.decode::<M>();
        if let Some(Err(e)) = &decoded {
            self.bad_requests += 1;
            if let Some(suppressed) = self.warn.allow() {
                tracing::warn!(key = %self.key, bad_requests = self.bad_requests, suppressed, "refused a malformed request: {e}");
            }
        }
        decoded
    }

    /// The next pending request, if any.
    pub fn try_next(&self) -> Option<Request> {
        self.inner
            .try_recv()
            .ok()
            .flatten()
            .map(|query| Request { query })
    }
}

/// Reply format chosen by the selector parameter `format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Postcard,
    Json,
}

/// One request to a queryable.
pub struct Request {
    query: Query,
}

impl Request {
    pub fn format(&self) -> Format {
        match self.query.parameters().get("format") {
            Some("json") => Format::Json,
            _ => Format::Postcard,
        }
    }

    /// The selector as received (for logs).
    pub fn selector(&self) -> String {
        self.query.selector().to_string()
    }

    /// The request payload in the request's format; None when the query carries no payload.
    pub fn decode<M: Message>(&self) -> Option<Result<M, DecodeError>> {
        let bytes = self.query.payload()?.to_bytes();
        if bytes.is_empty() {
            return None;
        }
        Some(match self.format() {
            Format::Postcard => decode(&bytes),
            Format::Json => decode_json(&bytes),
        })
    }

    /// Replies with `message` in the request's format.
    pub fn reply<M: Message>(&self, message: &M) -> Result<(), BusError> {
        let payload = match self.format() {
            Format::Postcard => encode(message),
            Format::Json => encode_json(message),
        };
        let key = self.query.key_expr().clone();
        self.query
            .reply(key, payload)
            .wait()
            .map_err(zenoh_err("reply"))
    }

    /// Replies with an error text (e.g. a request that did not decode).
    pub fn reply_error(&self, reason: &str) -> Result<(), BusError> {
        self.query
            .reply_err(reason.to_string())
            .wait()
            .map_err(zenoh_err("reply error"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_build_a_peer_config_without_multicast() {
        let o = BusOptions {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        };
        let c = o.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(c
            .get_json("connect/endpoints")
            .unwrap()
            .contains("tcp/127.0.0.1:7447"));
        let bad = BusOptions {
            mode: Some("boss".into()),
            ..Default::default()
        };
        assert!(bad.to_config().unwrap_err().to_string().contains("mode"));
        let missing = BusOptions {
            config_file: Some("/nonexistent.json5".into()),
            ..Default::default()
        };
        assert!(missing.to_config().is_err());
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

#[cfg(test)]
mod endpoint_tests {
    use super::check_endpoint;

    #[test]
    fn endpoints_are_checked() {
        for good in [
            "tcp/127.0.0.1:7447",
            "tls/robot-a:7447",
            "tcp/[::1]:7447",
            "udp/10.0.0.1:0",
        ] {
            assert_eq!(check_endpoint(good), Ok(()), "{good}");
        }
        for bad in [
            "127.0.0.1:7447",
            "tcp/127.0.0.1",
            "tcp/127.0.0.1:99999",
            "tcp/:7447",
            "carrier-pigeon/a:1",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
    }
}

#[cfg(test)]
mod deploy_config_tests {
    use super::check_config_file;

    /// Every Zenoh configuration shipped in deploy/zenoh loads as zenoh reads it.
    #[test]
    fn shipped_zenoh_configs_load() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        let mut dirs = vec![root];
        let mut checked = 0;
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    dirs.push(path);
                } else if path.extension().is_some_and(|e| e == "json5") {
                    check_config_file(&path).unwrap_or_else(|e| panic!("{e}"));
                    checked += 1;
                }
            }
        }
        assert!(checked >= 9, "{checked} configs");
    }
}
