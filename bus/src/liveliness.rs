//! Liveliness: a node's token, the tokens alive now, and a watch kept up to date.

use std::time::Duration;

use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;
use zenoh::Wait;

pub use zenoh::liveliness::LivelinessToken;

use crate::{zenoh_err, Bus, BusError};

impl Bus {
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

    /// Waits (bounded by `within`) until this session has a link to a router; true when it
    /// has. A liveliness query asked after that is answered with every token the router
    /// knows, at once (the router replies and closes it).
    pub fn wait_router(&self, within: Duration) -> bool {
        panto_runtime::process::wait_until(within, || {
            self.session.info().routers_zid().wait().next().map(|_| ())
        })
        .is_some()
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
