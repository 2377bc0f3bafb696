//! Typed streams: publishers with per-stream QoS, bounded FIFO subscribers that count and drop
//! what does not decode, and raw callback subscribers for recorders.

use std::marker::PhantomData;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use panto_protocol::{decode, encode, Message};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

use panto_runtime::logging::RateLimit;

use crate::{inject, zenoh_err, Bus, BusError, Format};

/// Quality of service of one stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamQos {
    /// Control samples (sensors, commands, estimates): real-time priority, express (no
    /// batching delay), blocking congestion control so that lockstep never loses a step.
    Control,
    /// Evaluation, recording and viewing (truth, controller events): lower priority, and
    /// dropped rather than waited for when a receiver's queue is full, so that no slow
    /// subscriber ever blocks a node. Receivers count what they missed by the step indices.
    Telemetry,
}

impl Bus {
    pub fn publisher<M: Message>(
        &self,
        key: &str,
        qos: StreamQos,
    ) -> Result<Publisher<M>, BusError> {
        Ok(Publisher {
            inner: self.declare_publisher(key, qos, crate::encoding::<M>(Format::Postcard))?,
            _m: PhantomData,
        })
    }

    /// The one place a stream's QoS becomes zenoh settings (typed publishers and the bench's
    /// ping-pong, so that the floor is measured with exactly the nodes' settings).
    pub(crate) fn declare_publisher(
        &self,
        key: &str,
        qos: StreamQos,
        encoding: Encoding,
    ) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
        let builder = self
            .session
            .declare_publisher(key.to_string())
            .encoding(encoding);
        let builder = match qos {
            StreamQos::Control => builder
                .priority(Priority::RealTime)
                .express(true)
                .congestion_control(CongestionControl::Block),
            StreamQos::Telemetry => builder
                .priority(Priority::Data)
                .congestion_control(CongestionControl::Drop),
        };
        builder
            .wait()
            .map_err(zenoh_err(format!("declare publisher {key}")))
    }

    /// The FIFO subscriber behind [`Self::subscriber`] (and the bench's ping-pong).
    pub(crate) fn declare_fifo(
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
        Ok(Subscriber {
            inner,
            decoder: StreamDecoder::new(self, key),
        })
    }

    /// A subscriber that decodes each sample and hands it to `on_message` on zenoh's receive
    /// thread: no queue, and no other thread woken in between (a node's step runs where the
    /// sample was read, as zenoh's own ping-pong answers). `on_message` must not block on
    /// anything a receive thread delivers; it may publish. Malformed samples and the fault
    /// injector are handled as by [`Self::subscriber`], and counted.
    pub fn subscribe_inline<M: Message + Send + 'static>(
        &self,
        key: &str,
        on_message: impl Fn(M) + Send + Sync + 'static,
    ) -> Result<InlineSubscriber<M>, BusError> {
        let decoder = Arc::new(Mutex::new(StreamDecoder::<M>::new(self, key)));
        let shared = Arc::clone(&decoder);
        let inner = self
            .session
            .declare_subscriber(key.to_string())
            .callback(move |sample| {
                // The decoder's lock is released before `on_message` runs, so that a node
                // reading the counters under its own lock never waits on this thread.
                let (message, late) = match shared.lock() {
                    Ok(mut d) => {
                        let message = d.decode(&sample);
                        (message, d.held_back())
                    }
                    Err(_) => return,
                };
                message.into_iter().chain(late).for_each(&on_message);
            })
            .wait()
            .map_err(zenoh_err(format!("declare subscriber {key}")))?;
        Ok(InlineSubscriber {
            _inner: inner,
            counters: StreamCounters(decoder),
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
    /// Watches `key_expr` for the Zenoh encoding its publications declare: the first sample's
    /// (a probe for tools such as the conformance kit; the recorder does not pay for it).
    pub fn encoding_probe(&self, key_expr: &str) -> Result<EncodingProbe, BusError> {
        let seen = Arc::new(Mutex::new(None));
        let first = Arc::clone(&seen);
        let inner = self
            .session
            .declare_subscriber(key_expr.to_string())
            .callback(move |sample| {
                let mut first = first.lock().unwrap_or_else(|p| p.into_inner());
                if first.is_none() {
                    *first = Some(sample.encoding().to_string());
                }
            })
            .wait()
            .map_err(zenoh_err(format!("declare subscriber {key_expr}")))?;
        Ok(EncodingProbe {
            _inner: inner,
            seen,
        })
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

/// What [`Bus::encoding_probe`] saw; undeclared when dropped.
pub struct EncodingProbe {
    _inner: zenoh::pubsub::Subscriber<()>,
    seen: Arc<Mutex<Option<String>>>,
}

impl EncodingProbe {
    /// The encoding of the first sample, once one came.
    pub fn seen(&self) -> Option<String> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// One sample as received: its key and undecoded payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    pub key: String,
    pub payload: Vec<u8>,
}

/// A subscriber whose messages are handled on zenoh's receive thread
/// ([`Bus::subscribe_inline`]); undeclared when dropped.
pub struct InlineSubscriber<M> {
    _inner: zenoh::pubsub::Subscriber<()>,
    counters: StreamCounters<M>,
}

impl<M> InlineSubscriber<M> {
    /// What it counts, readable from anywhere (a node's stats).
    pub fn counters(&self) -> StreamCounters<M> {
        self.counters.clone()
    }
}

/// The counters of an [`InlineSubscriber`]: malformed samples and injected faults.
pub struct StreamCounters<M>(Arc<Mutex<StreamDecoder<M>>>);

impl<M> Clone for StreamCounters<M> {
    fn clone(&self) -> Self {
        StreamCounters(Arc::clone(&self.0))
    }
}

impl<M: Message> StreamCounters<M> {
    pub fn decode_errors(&self) -> u64 {
        self.0.lock().map_or(0, |d| d.decode_errors)
    }

    /// As [`Subscriber::injected`].
    pub fn injected(&self) -> Option<(u64, u64)> {
        self.0.lock().ok().and_then(|d| d.injected())
    }
}

/// Undeclares its callback subscriber when dropped.
pub struct RawSubscriber {
    _inner: zenoh::pubsub::Subscriber<()>,
}

/// Typed subscriber with a bounded queue.
pub struct Subscriber<M> {
    inner: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    decoder: StreamDecoder<M>,
}

/// One stream's receiving end without the queue: decodes, counts and warns (rate-limited)
/// about what does not decode, and applies the fault injector. Shared by the FIFO
/// [`Subscriber`] and the [`InlineSubscriber`].
struct StreamDecoder<M> {
    key: String,
    decode_errors: u64,
    warn: RateLimit,
    inject: Option<inject::Injector<M>>,
}

impl<M: Message> StreamDecoder<M> {
    fn new(bus: &Bus, key: &str) -> Self {
        StreamDecoder {
            key: key.to_string(),
            decode_errors: 0,
            warn: RateLimit::new(),
            inject: bus
                .faults
                .as_ref()
                .filter(|f| f.applies_to(key))
                .map(|f| inject::Injector::new(f, key)),
        }
    }

    /// The message in `sample`, unless it does not decode or the injector drops or holds it.
    fn decode(&mut self, sample: &Sample) -> Option<M> {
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

    /// A message the fault injector held back, due now.
    fn held_back(&mut self) -> Option<M> {
        self.inject.as_mut().and_then(inject::Injector::take_ready)
    }

    fn injected(&self) -> Option<(u64, u64)> {
        self.inject.as_ref().map(|i| (i.dropped, i.reordered))
    }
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
        self.decoder.decode_errors
    }

    /// Samples (dropped, held back and delivered late) by the fault injector, if any.
    pub fn injected(&self) -> Option<(u64, u64)> {
        self.decoder.injected()
    }

    fn held_back(&mut self) -> Option<M> {
        self.decoder.held_back()
    }

    /// The next well-formed message, if one is queued.
    pub fn try_recv(&mut self) -> Option<M> {
        if let Some(m) = self.held_back() {
            return Some(m);
        }
        while let Ok(Some(sample)) = self.inner.try_recv() {
            if let Some(m) = self.decoder.decode(&sample) {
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
                    if let Some(m) = self.decoder.decode(&sample) {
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
