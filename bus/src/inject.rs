//! Sample loss and reordering injected on receive, for fault tests (`--inject-faults`).
//!
//! A subscriber with an injector drops each sample with probability `drop`, and holds one back
//! with probability `reorder` to deliver it right after the next one. The draws come from a
//! seeded generator per stream, so a run's faults are the same for the same seed and traffic.

pub use panto_runtime::faults::Faults;

/// One stream's injector.
#[derive(Debug)]
pub(crate) struct Injector<M> {
    state: u64,
    drop: f64,
    reorder: f64,
    held: Option<M>,
    ready: Option<M>,
    pub(crate) dropped: u64,
    pub(crate) reordered: u64,
}

impl<M> Injector<M> {
    pub(crate) fn new(faults: &Faults, key: &str) -> Self {
        // FNV-1a of the key: each stream draws its own sequence.
        let salt = key.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        Injector {
            state: faults.seed ^ salt,
            drop: faults.drop,
            reorder: faults.reorder,
            held: None,
            ready: None,
            dropped: 0,
            reordered: 0,
        }
    }

    /// splitmix64, as a uniform draw in [0, 1).
    fn draw(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// What to deliver now for a received message: it, or nothing (dropped or held back).
    /// A message held back is delivered by [`Injector::take_ready`] after the next one.
    pub(crate) fn pass(&mut self, message: M) -> Option<M> {
        if self.draw() < self.drop {
            self.dropped += 1;
            return None;
        }
        if self.held.is_none() && self.draw() < self.reorder {
            self.held = Some(message);
            self.reordered += 1;
            return None;
        }
        if let Some(held) = self.held.take() {
            self.ready = Some(held);
        }
        Some(message)
    }

    pub(crate) fn take_ready(&mut self) -> Option<M> {
        self.ready.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_and_reorders_at_the_asked_rates_and_delivers_the_held_one_next() {
        let faults: Faults = "drop=0.1,reorder=0.1,seed=9".parse().unwrap();
        let mut inj = Injector::new(&faults, "k");
        let mut out = Vec::new();
        for i in 0..100_000u64 {
            if let Some(m) = inj.pass(i) {
                out.push(m);
            }
            if let Some(m) = inj.take_ready() {
                out.push(m);
            }
        }
        let dropped = inj.dropped as f64 / 1e5;
        assert!((dropped - 0.1).abs() < 0.01, "{dropped}");
        // Each hold is one late sample: it comes right after a newer one.
        let late = out.windows(2).filter(|w| w[1] < w[0]).count() as u64;
        assert!(inj.reordered > 5_000, "{}", inj.reordered);
        assert!(
            late + 1 >= inj.reordered && late <= inj.reordered,
            "{late} {}",
            inj.reordered
        );
        assert_eq!(
            out.len() as u64 + inj.dropped + u64::from(inj.held.is_some()),
            100_000
        );
    }
}
