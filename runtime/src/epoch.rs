//! Run numbers (epochs): every sample carries its run's, so a restarted plant or a new reset is
//! told from the run before it.

use std::sync::atomic::{AtomicU32, Ordering};

/// A run number (epoch) drawn from the clock, never 0: a restarted plant or a new reset is
/// told from the run before it.
pub fn fresh_epoch() -> u32 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.subsec_nanos().wrapping_add(d.as_secs() as u32) | 1)
}

/// A run number no earlier call in this process returned (wrapping), starting at a
/// [`fresh_epoch`], so that two supervisors in a row do not reuse each other's.
pub fn next_epoch() -> u32 {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let _ = NEXT.compare_exchange(0, fresh_epoch(), Ordering::Relaxed, Ordering::Relaxed);
    NEXT.fetch_add(1, Ordering::Relaxed)
}
