//! The observer node's intake, without the bus: which received sensor samples the
//! [`Observer`] steps on, by run and by order. The node loop only moves bytes: it hands each
//! decoded sample here and publishes what comes back.
//!
//! A sample of another run that no reset announced (a restarted plant) restarts the observer;
//! late samples, and samples of runs left behind, are dropped and counted. The plant
//! republishes Sensors(k) while it waits: the observer then republishes its Estimate(k), for a
//! controller that joined after the first one.

use panto_model::Config;
use panto_protocol::{Arrival, Estimate, Run, Runs, Sensors, StreamOrder};

use crate::Observer;

/// What to do with a received sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intake {
    /// Step on it ([`ObserverIntake::step`]).
    Step(Sensors),
    /// The plant's sample again: publish this estimate again.
    Republish(Estimate),
    /// Late, of another run, or a repeat with nothing to repeat.
    Drop,
}

/// The observer with its run and stream bookkeeping.
#[derive(Debug, Clone)]
pub struct ObserverIntake {
    config: Config,
    observer: Observer,
    latest: Option<Estimate>,
    runs: Runs,
    order: StreamOrder,
    /// Samples dropped as stale: runs not followed, and older samples a newer one replaced.
    pub stale: u64,
}

impl ObserverIntake {
    pub fn new(config: &Config) -> ObserverIntake {
        ObserverIntake {
            config: *config,
            observer: Observer::from_config(config),
            latest: None,
            runs: Runs::default(),
            order: StreamOrder::new(),
            stale: 0,
        }
    }

    /// Files a received sample.
    pub fn admit(&mut self, s: Sensors) -> Intake {
        let run = self.runs.follow(s.header.epoch);
        if run == Run::NotFollowed {
            self.stale += 1;
            return Intake::Drop;
        }
        if let Run::Started { .. } = run {
            // A new run (the plant was reset or restarted): start afresh.
            self.observer.reset();
            self.order.forget();
            self.latest = None;
        }
        match self.order.arrive(&s.header) {
            Arrival::Late => Intake::Drop,
            Arrival::Repeat => match self.latest.filter(|e| e.header.seq == s.header.seq) {
                Some(e) => Intake::Republish(e),
                None => Intake::Drop,
            },
            Arrival::NewRun | Arrival::Next { .. } => Intake::Step(s),
        }
    }

    /// One observer step on an admitted sample.
    pub fn step(&mut self, s: &Sensors) -> Estimate {
        let estimate = self.observer.step(s);
        self.latest = Some(estimate);
        estimate
    }

    /// A reset into run `epoch` (None: the next run seen): a fresh observer.
    pub fn reset(&mut self, epoch: Option<u32>) {
        self.observer = Observer::from_config(&self.config);
        self.latest = None;
        self.order.forget();
        self.runs.reset(epoch);
    }

    /// The newest estimate (what the estimate queryable answers).
    pub fn latest(&self) -> Option<&Estimate> {
        self.latest.as_ref()
    }

    pub fn observer(&self) -> &Observer {
        &self.observer
    }

    pub fn order(&self) -> &StreamOrder {
        &self.order
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    fn sample(epoch: u32, seq: u64) -> Sensors {
        Sensors {
            header: Header::new(seq, seq * 100_000).in_epoch(epoch),
            encoder_counts: [0, 0],
            psd_counts: [15_000, 65_000],
            applied_current_a: [0.0, 0.0],
            flags: 0,
        }
    }

    fn intake() -> ObserverIntake {
        ObserverIntake::new(&Config::default_config().unwrap())
    }

    #[test]
    fn samples_in_order_are_stepped_and_a_late_one_is_dropped() {
        let mut i = intake();
        for k in 0..3 {
            let Intake::Step(s) = i.admit(sample(5, k)) else {
                panic!("step {k}")
            };
            i.step(&s);
        }
        assert_eq!(i.admit(sample(5, 1)), Intake::Drop);
        assert_eq!(i.order().late, 1);
        assert!(matches!(i.admit(sample(5, 5)), Intake::Step(_)));
        assert_eq!(i.order().lost, 2);
    }

    #[test]
    fn a_repeated_sample_republishes_its_estimate() {
        let mut i = intake();
        let Intake::Step(s) = i.admit(sample(5, 0)) else {
            panic!()
        };
        let e = i.step(&s);
        assert_eq!(i.admit(sample(5, 0)), Intake::Republish(e));
        assert_eq!(i.observer().stats().samples, 1, "no second step");
    }

    #[test]
    fn a_restarted_plant_restarts_the_observer_and_the_old_run_is_stale() {
        let mut i = intake();
        for k in 0..10 {
            if let Intake::Step(s) = i.admit(sample(5, k)) {
                i.step(&s);
            }
        }
        assert!(matches!(i.admit(sample(9, 0)), Intake::Step(_)));
        assert_eq!(i.latest(), None, "nothing of the old run is served");
        assert_eq!(i.admit(sample(5, 10)), Intake::Drop);
        assert_eq!(i.stale, 1);
    }

    #[test]
    fn after_a_reset_only_the_announced_run_is_followed() {
        let mut i = intake();
        i.reset(Some(7));
        assert_eq!(i.admit(sample(5, 0)), Intake::Drop);
        assert!(matches!(i.admit(sample(7, 0)), Intake::Step(_)));
    }
}
