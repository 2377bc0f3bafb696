//! The small meters behind the stats queryables: latency percentiles, step rates and the fault
//! injector's counts.

use std::time::{Duration, Instant};

/// Latencies since creation or the last [`Self::clear`], as a log-linear histogram: 32 bins
/// per octave (percentiles within 3 %), exact below 32 ns, up to 2⁴⁰ ns (18 minutes), plus
/// the exact maximum. A push is a few integer operations, no allocation and no sort, so the
/// per-step path never pays for a percentile, and a stats request never sorts in the loop.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    bins: Box<[u64; HISTOGRAM_BINS]>,
    count: u64,
    max_ns: u64,
}

const SUB_BITS: u32 = 5;
const SUB: u64 = 1 << SUB_BITS;
const TOP_OCTAVE: u32 = 40;
const HISTOGRAM_BINS: usize = ((TOP_OCTAVE + 1 - SUB_BITS + 1) as usize) * SUB as usize;

impl LatencyHistogram {
    pub fn new() -> Self {
        LatencyHistogram {
            bins: Box::new([0; HISTOGRAM_BINS]),
            count: 0,
            max_ns: 0,
        }
    }

    pub fn push(&mut self, d: Duration) {
        self.push_ns(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    /// A latency in µs; negative and non-finite values count as zero.
    pub fn push_us(&mut self, us: f64) {
        let ns = if us.is_finite() && us > 0.0 {
            (us * 1e3).round() as u64
        } else {
            0
        };
        self.push_ns(ns);
    }

    pub fn push_ns(&mut self, ns: u64) {
        let ns = ns.min((1 << (TOP_OCTAVE + 1)) - 1);
        self.bins[bin_of(ns)] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Adds `other`'s latencies to these, as if each had been pushed here.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (mine, theirs) in self.bins.iter_mut().zip(other.bins.iter()) {
            *mine += theirs;
        }
        self.count += other.count;
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    pub fn clear(&mut self) {
        self.bins.fill(0);
        self.count = 0;
        self.max_ns = 0;
    }

    /// The value at quantile `p` (0..=1) in µs: the middle of its bin (never above the
    /// maximum seen); 0 when empty.
    pub fn quantile_us(&self, p: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((p.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                let (low, width) = bin_range(i);
                return (low as f64 + 0.5 * (width - 1) as f64).min(self.max_ns as f64) / 1e3;
            }
        }
        self.max_ns as f64 / 1e3
    }

    /// (p50, p99, max) in µs; zeros when empty.
    pub fn percentiles(&self) -> (f64, f64, f64) {
        (
            self.quantile_us(0.5),
            self.quantile_us(0.99),
            self.max_ns as f64 / 1e3,
        )
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Bin of a value below 2^(TOP_OCTAVE + 1): exact below `SUB`, then `SUB` bins per octave.
fn bin_of(ns: u64) -> usize {
    if ns < SUB {
        return ns as usize;
    }
    let octave = 63 - ns.leading_zeros();
    let sub = (ns >> (octave - SUB_BITS)) & (SUB - 1);
    ((octave - SUB_BITS + 1) as u64 * SUB + sub) as usize
}

/// (lowest value, width) of bin `i`.
fn bin_range(i: usize) -> (u64, u64) {
    let i = i as u64;
    if i < SUB {
        return (i, 1);
    }
    let octave = (i / SUB) as u32 + SUB_BITS - 1;
    let sub = i % SUB;
    let width = 1u64 << (octave - SUB_BITS);
    ((1u64 << octave) + sub * width, width)
}

/// Steps per second over the last full second.
#[derive(Debug, Clone)]
pub struct RateMeter {
    started: Instant,
    window_start: Instant,
    window_steps: u64,
    rate_hz: f64,
}

impl RateMeter {
    pub fn new() -> Self {
        let now = Instant::now();
        RateMeter {
            started: now,
            window_start: now,
            window_steps: 0,
            rate_hz: 0.0,
        }
    }

    pub fn tick(&mut self) {
        self.window_steps += 1;
        let elapsed = self.window_start.elapsed();
        if elapsed >= Duration::from_secs(1) {
            self.rate_hz = self.window_steps as f64 / elapsed.as_secs_f64();
            self.window_start = Instant::now();
            self.window_steps = 0;
        }
    }

    /// The last full window's rate, or the current partial one if none is complete.
    pub fn rate_hz(&self) -> f64 {
        if self.rate_hz > 0.0 {
            self.rate_hz
        } else {
            let t = self.window_start.elapsed().as_secs_f64();
            if t > 0.0 {
                self.window_steps as f64 / t
            } else {
                0.0
            }
        }
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

impl Default for RateMeter {
    fn default() -> Self {
        Self::new()
    }
}

/// The fault injector's counts over a node's received streams, when one runs.
pub fn injected_counters(streams: &[Option<(u64, u64)>]) -> Option<panto_protocol::Injected> {
    if streams.iter().all(Option::is_none) {
        return None;
    }
    let (dropped, late) = streams
        .iter()
        .flatten()
        .fold((0, 0), |(d, l), (dd, ll)| (d + dd, l + ll));
    Some(panto_protocol::Injected { dropped, late })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_are_within_three_percent() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.percentiles(), (0.0, 0.0, 0.0));
        for i in 1..=10_000u64 {
            h.push(Duration::from_micros(i));
        }
        let (p50, p99, max) = h.percentiles();
        assert!((p50 - 5000.0).abs() < 0.03 * 5000.0, "p50 {p50}");
        assert!((p99 - 9900.0).abs() < 0.03 * 9900.0, "p99 {p99}");
        assert_eq!(max, 10_000.0);
        assert_eq!(h.count(), 10_000);
        h.clear();
        assert_eq!(h.percentiles(), (0.0, 0.0, 0.0));
        // Small values are exact; huge and invalid ones are clamped, never a panic.
        h.push_ns(7);
        assert_eq!(h.quantile_us(1.0), 0.007);
        h.push_us(f64::NAN);
        h.push_us(-3.0);
        h.push(Duration::from_secs(1 << 20));
        assert_eq!(h.count(), 4);
        assert!(h.quantile_us(1.0) > 1e9);
    }

    #[test]
    fn merged_histograms_are_one_histogram_of_both() {
        let mut odd = LatencyHistogram::new();
        let mut even = LatencyHistogram::new();
        let mut all = LatencyHistogram::new();
        for i in 1..=2_000u64 {
            let h = if i % 2 == 1 { &mut odd } else { &mut even };
            h.push(Duration::from_micros(i));
            all.push(Duration::from_micros(i));
        }
        odd.merge(&even);
        assert_eq!(odd.count(), all.count());
        assert_eq!(odd.percentiles(), all.percentiles());
        assert_eq!(odd.quantile_us(0.9), all.quantile_us(0.9));
    }

    #[test]
    fn every_value_falls_in_its_own_bin() {
        for ns in (0..100_000u64).chain([1 << 20, (1 << 41) - 1]) {
            let (low, width) = bin_range(bin_of(ns));
            assert!(
                low <= ns && ns < low + width,
                "{ns}: [{low}, {})",
                low + width
            );
            assert!(bin_of(ns) < HISTOGRAM_BINS);
        }
    }
}
