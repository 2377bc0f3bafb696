//! Queryables polled from the node loop, their requests and replies (postcard, or JSON with
//! `format=json`), and the client side's queries.

use std::sync::mpsc::{Receiver, TrySendError};
use std::time::{Duration, Instant};

use panto_protocol::{
    admission, decode, decode_json, encode, encode_json, DecodeError, Message, RequestError,
};
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::Query;
use zenoh::Wait;

use panto_runtime::logging::RateLimit;

use crate::{zenoh_err, Bus, BusError};

impl Bus {
    /// Queryables of `services`' keys whose requests queue, in arrival order, on one channel
    /// that [`Requests::next_timeout`] waits on, each with its service (a node's own enum, so
    /// that its dispatch is a `match` the compiler checks is complete): a node whose steps run on zenoh's receive thread
    /// ([`Bus::subscribe_inline`]) serves its requests from its own thread, woken only when
    /// one comes. A request that finds the queue full is answered with an error at once.
    pub fn requests<S: Copy>(&self, services: &[(S, String)]) -> Result<Requests<S>, BusError> {
        let keys: Vec<String> = services.iter().map(|(_, key)| key.clone()).collect();
        let (tx, rx) = std::sync::mpsc::sync_channel(REQUESTS_QUEUED);
        let queryables = keys
            .iter()
            .enumerate()
            .map(|(index, key)| {
                let tx = tx.clone();
                self.session
                    .declare_queryable(key.clone())
                    .callback(move |query| {
                        if let Err(TrySendError::Full((_, query))) = tx.try_send((index, query)) {
                            let _ = query
                                .reply_err(format!("busy: {REQUESTS_QUEUED} requests queued"))
                                .wait();
                        }
                    })
                    .wait()
                    .map_err(zenoh_err(format!("declare queryable {key}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Requests {
            _queryables: queryables,
            queue: rx,
            services: services.to_vec(),
            bad_requests: 0,
            warn: RateLimit::new(),
        })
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
    /// Queries `key` with an optional postcard request and decodes every postcard reply, once
    /// a queryable matches `key` (waited for up to `timeout`: a node that has just started is
    /// asked, not reported missing). Replies that fail to decode are errors, one per reply.
    pub fn get<Req: Message, Rep: Message>(
        &self,
        key: &str,
        request: Option<&Req>,
        timeout: Duration,
    ) -> Result<Answer<Rep>, BusError> {
        let Some(querier) = self.matched_querier(key, timeout)? else {
            return Ok(Answer::Unmatched);
        };
        let mut builder = querier.get();
        if let Some(req) = request {
            builder = builder.payload(encode(req));
        }
        let replies = builder.wait().map_err(zenoh_err(format!("get {key}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            if !is_timeout(&reply) {
                out.push(decode_reply(&reply));
            }
        }
        Ok(Answer::Replies(out))
    }

    /// True once a queryable matches `key` (as seen by this session), false if none did
    /// within `timeout`.
    pub fn wait_matched(&self, key: &str, timeout: Duration) -> Result<bool, BusError> {
        Ok(self.matched_querier(key, timeout)?.is_some())
    }

    /// A querier of `key` once some queryable matches it, or None when none did within
    /// `timeout`.
    fn matched_querier(
        &self,
        key: &str,
        timeout: Duration,
    ) -> Result<Option<zenoh::query::Querier<'static>>, BusError> {
        let deadline = Instant::now() + timeout;
        let querier = self
            .session
            .declare_querier(key.to_string())
            .timeout(timeout)
            .wait()
            .map_err(zenoh_err(format!("declare querier {key}")))?;
        let listener = querier
            .matching_listener()
            .wait()
            .map_err(zenoh_err(format!("matching listener {key}")))?;
        let mut matching = querier
            .matching_status()
            .wait()
            .map_err(zenoh_err(format!("matching status {key}")))?
            .matching();
        while !matching {
            let left = deadline.saturating_duration_since(Instant::now());
            match listener.recv_timeout(left) {
                Ok(Some(status)) => matching = status.matching(),
                _ => return Ok(None),
            }
        }
        drop(listener);
        Ok(Some(querier))
    }

    /// [`Bus::get`] without blocking a thread: many queries wait together on one task (the
    /// supervisor's `status` asks every node at once).
    pub async fn get_async<Req: Message, Rep: Message>(
        &self,
        key: &str,
        request: Option<&Req>,
        timeout: Duration,
    ) -> Result<Vec<Result<Rep, ReplyError>>, BusError> {
        let mut builder = self.session.get(key.to_string()).timeout(timeout);
        if let Some(req) = request {
            builder = builder.payload(encode(req));
        }
        let replies = builder.await.map_err(zenoh_err(format!("get {key}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if !is_timeout(&reply) {
                out.push(decode_reply(&reply));
            }
        }
        Ok(out)
    }

    /// Asks every `(selector, payload)` at once and waits for all their replies together
    /// (one `timeout` in all, not one each): each reply with the key it came from (None for
    /// an error reply). What a probe of many keys needs, e.g. an attack test.
    pub fn get_raw_all(
        &self,
        queries: &[(String, Option<Vec<u8>>)],
        timeout: Duration,
    ) -> Result<Vec<Vec<RawReply>>, BusError> {
        let mut pending = Vec::new();
        for (selector, payload) in queries {
            let mut builder = self.session.get(selector.clone()).timeout(timeout);
            if let Some(p) = payload {
                builder = builder.payload(p.clone());
            }
            pending.push(
                builder
                    .wait()
                    .map_err(zenoh_err(format!("get {selector}")))?,
            );
        }
        Ok(pending
            .into_iter()
            .map(|replies| {
                let mut out = Vec::new();
                while let Ok(reply) = replies.recv() {
                    if is_timeout(&reply) {
                        continue;
                    }
                    out.push(match reply.result() {
                        Ok(sample) => RawReply {
                            key: Some(sample.key_expr().to_string()),
                            payload: Ok(sample.payload().to_bytes().into_owned()),
                        },
                        Err(e) => RawReply {
                            key: None,
                            payload: Err(ReplyError::refused(e)),
                        },
                    });
                }
                out
            })
            .collect())
    }

    /// Queries `selector` (which may carry `?format=json`) and returns the raw reply payloads.
    pub fn get_raw(
        &self,
        selector: &str,
        payload: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<Vec<Result<Vec<u8>, ReplyError>>, BusError> {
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
                Err(e) => Err(ReplyError::refused(e)),
            });
        }
        Ok(out)
    }
}

/// One reply of [`Bus::get_raw_all`]: the key it came from (None: an error reply) and its
/// payload or the error reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawReply {
    pub key: Option<String>,
    pub payload: Result<Vec<u8>, ReplyError>,
}

/// Why one reply to a query holds no message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// The queryable answered with an error reply (e.g. "no estimate yet"): its text.
    #[error("error reply: {0}")]
    Refused(String),
    /// The reply's payload is not the message expected.
    #[error(transparent)]
    Undecodable(#[from] DecodeError),
}

impl ReplyError {
    /// An error reply as zenoh delivers it; its text is not trusted to be UTF-8.
    fn refused(error: &zenoh::query::ReplyError) -> Self {
        Self::Refused(String::from_utf8_lossy(&error.payload().to_bytes()).into_owned())
    }

    /// The error reply's text; None when the reply did not decode.
    pub fn refusal(&self) -> Option<&str> {
        match self {
            Self::Refused(text) => Some(text),
            Self::Undecodable(_) => None,
        }
    }
}

/// What a query to one key found.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer<Rep> {
    /// No queryable matched the key within the timeout: nothing serves it.
    Unmatched,
    /// The replies (possibly none: the queryable did not answer in time).
    Replies(Vec<Result<Rep, ReplyError>>),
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
        decode_counted(request, &mut self.bad_requests, &mut self.warn)
    }

    /// The request as a command (see [`Request::command`]); one that does not decode is
    /// counted, with a rate-limited warning.
    pub fn command<M: Message>(&mut self, request: &Request) -> Result<M, RequestError> {
        command_counted(request, &mut self.bad_requests, &mut self.warn)
    }

    /// The next pending request, if any.
    pub fn try_next(&self) -> Option<Request> {
        self.inner.try_recv().ok().flatten().map(|query| Request {
            query,
            key: self.key.clone(),
        })
    }
}

/// Requests queued by one node's queryables at most ([`Bus::requests`]).
const REQUESTS_QUEUED: usize = 64;

/// A node's queryables, served from one queue ([`Bus::requests`]); undeclared when dropped.
pub struct Requests<S> {
    _queryables: Vec<zenoh::query::Queryable<()>>,
    queue: Receiver<(usize, Query)>,
    services: Vec<(S, String)>,
    bad_requests: u64,
    warn: RateLimit,
}

impl<S: Copy> Requests<S> {
    /// The next request within `timeout`, with the service of its key.
    pub fn next_timeout(&self, timeout: Duration) -> Option<(S, Request)> {
        let (index, query) = self.queue.recv_timeout(timeout).ok()?;
        // Every index sent is one of `services` (the callbacks are made from it).
        let (service, key) = self.services.get(index)?;
        Some((
            *service,
            Request {
                query,
                key: key.clone(),
            },
        ))
    }

    /// Requests whose payload did not decode, over every key.
    pub fn bad_requests(&self) -> u64 {
        self.bad_requests
    }

    /// As [`Queryable::decode`].
    pub fn decode<M: Message>(&mut self, request: &Request) -> Option<Result<M, DecodeError>> {
        decode_counted(request, &mut self.bad_requests, &mut self.warn)
    }

    /// As [`Queryable::command`].
    pub fn command<M: Message>(&mut self, request: &Request) -> Result<M, RequestError> {
        command_counted(request, &mut self.bad_requests, &mut self.warn)
    }
}

/// The request as a command; a refusal by the admission rule (a wildcard, no payload, too
/// large) is not counted (it is what a user looking around sends), a payload that does not
/// decode is.
fn command_counted<M: Message>(
    request: &Request,
    bad_requests: &mut u64,
    warn: &mut RateLimit,
) -> Result<M, RequestError> {
    match request.command::<M>() {
        Err(NotTaken::Refused(refusal)) => {
            tracing::debug!(key = %request.key, "refused: {refusal}");
            Err(refusal.to_request_error())
        }
        Err(NotTaken::Malformed(e)) => {
            *bad_requests += 1;
            if let Some(suppressed) = warn.allow() {
                tracing::warn!(key = %request.key, bad_requests = *bad_requests, suppressed, "refused a malformed request: {e}");
            }
            Err(RequestError::request(e.to_string()))
        }
        Ok(m) => Ok(m),
    }
}

/// Why a query was not taken as a command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotTaken {
    /// The admission rule said no before decoding ([`admission::admit_command`]).
    Refused(admission::Refusal),
    /// The payload does not decode as the request.
    Malformed(DecodeError),
}

/// The request's payload; one that does not decode is counted in `bad_requests`, with a
/// rate-limited warning naming the request's key.
fn decode_counted<M: Message>(
    request: &Request,
    bad_requests: &mut u64,
    warn: &mut RateLimit,
) -> Option<Result<M, DecodeError>> {
    let decoded = request.decode::<M>();
    if let Some(Err(e)) = &decoded {
        *bad_requests += 1;
        if let Some(suppressed) = warn.allow() {
            tracing::warn!(key = %request.key, bad_requests = *bad_requests, suppressed, "refused a malformed request: {e}");
        }
    }
    decoded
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
    /// The queryable's own key: replies carry it, so that a query on a wildcard
    /// (`panto/r0/*/stats`) tells which node answered.
    key: String,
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

    /// The query's key expression as received (a wildcard such as `panto/**` when the user
    /// asked for one); replies carry the queryable's own key instead.
    pub fn asked(&self) -> &str {
        self.query.key_expr().as_str()
    }

    /// The request payload in the request's format; None when the query carries no payload.
    /// A payload larger than [`admission::MAX_REQUEST_BYTES`] is refused before decoding.
    pub fn decode<M: Message>(&self) -> Option<Result<M, DecodeError>> {
        let bytes = self.query.payload()?.to_bytes();
        if bytes.is_empty() {
            return None;
        }
        if let Err(refusal) = admission::check_size(&bytes) {
            return Some(Err(DecodeError::Malformed(refusal.to_string())));
        }
        Some(self.decode_bytes(&bytes))
    }

    /// The request as a command for this queryable: only a query of exactly its own key, with
    /// a payload of at most [`admission::MAX_REQUEST_BYTES`] that decodes as `M`
    /// ([`admission::admit_command`]); a wildcard or an empty query is refused, naming why,
    /// before anything is decoded.
    pub fn command<M: Message>(&self) -> Result<M, NotTaken> {
        let bytes = self
            .query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let admitted =
            admission::admit_command(self.asked(), &self.key, &bytes).map_err(NotTaken::Refused)?;
        self.decode_bytes(admitted).map_err(NotTaken::Malformed)
    }

    fn decode_bytes<M: Message>(&self, bytes: &[u8]) -> Result<M, DecodeError> {
        match self.format() {
            Format::Postcard => decode(bytes),
            Format::Json => decode_json(bytes),
        }
    }

    /// Replies with `message` in the request's format, JSON marked as such (zenohd's REST
    /// plugin then embeds it as JSON rather than base64).
    pub fn reply<M: Message>(&self, message: &M) -> Result<(), BusError> {
        let payload = match self.format() {
            Format::Postcard => encode(message),
            Format::Json => encode_json(message),
        };
        let encoding = crate::encoding::<M>(self.format());
        self.query
            .reply(self.key.clone(), payload)
            .encoding(encoding)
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

/// Zenoh's own error reply for a query that nobody answered in time (from this session or
/// from a router on the way): no reply, not a reply.
fn is_timeout(reply: &zenoh::query::Reply) -> bool {
    reply
        .result()
        .err()
        .is_some_and(|e| e.payload().to_bytes().as_ref() == b"Timeout")
}

/// One reply of a typed query: the decoded message, or why there is none.
fn decode_reply<Rep: Message>(reply: &zenoh::query::Reply) -> Result<Rep, ReplyError> {
    match reply.result() {
        Ok(sample) => Ok(decode::<Rep>(&sample.payload().to_bytes())?),
        Err(e) => Err(ReplyError::refused(e)),
    }
}
