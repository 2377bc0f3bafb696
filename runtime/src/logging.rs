//! Where a program's log lines go, and how a repeated warning is kept to one line per interval.

use std::time::{Duration, Instant};

/// Logs to stderr: `RUST_LOG` if set, else warnings of the stack and errors of zenoh, without
/// zenoh's reports of refused duplicate connections, which a full mesh of peers produces by
/// design when two peers dial each other at once.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "warn,zenoh=error,zenoh_transport::unicast::establishment=off",
        )
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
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
    fn rate_limit_allows_one_per_interval() {
        let mut r = RateLimit::new();
        assert_eq!(r.allow(), Some(0));
        assert_eq!(r.allow(), None);
        assert_eq!(r.allow(), None);
        r.last = Some(Instant::now() - RateLimit::INTERVAL);
        assert_eq!(r.allow(), Some(2));
    }
}
