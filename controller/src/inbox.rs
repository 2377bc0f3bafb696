//! The controller node's inbox, without the bus or the wall clock: which sensor samples are
//! answered (by run and order; a run no reset announced means the plant restarted), and which
//! estimate each step uses, with the wait policy of lockstep. Time comes in as an argument, so
//! every rule is unit-tested with a mock clock; the node loop only moves bytes and time.
//!
//! - **Admission**: samples of a run not followed are stale; in a followed run a late sample is
//!   dropped and a repeat (the plant republishing the step it waits at) is answered with the
//!   same command. The first sample of a run no reset announced is a plant restart.
//! - **Estimates** arrive in step order; a late or repeated one is dropped.
//! - **Selection**, realtime: the newest estimate of the run (the controller's own freshness
//!   check fades a stale one out). Lockstep, in DOB mode: Estimate(k − d), waited for up to
//!   [`ESTIMATE_WAIT`]; a newer one arriving first means it was lost. After a wait that ran
//!   out, the observer counts as lost: steps go on without waiting (the DOB fades out) until an
//!   estimate newer than the missing one arrives, so a dead observer never slows the loop.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use panto_protocol::{Arrival, Estimate, Run, Runs, Sensors, StreamOrder};

/// Longest wait for Estimate(k − d) in lockstep before stepping without it (shorter than the
/// plant's default step timeout, so that a dead observer never trips the plant).
pub const ESTIMATE_WAIT: Duration = Duration::from_secs(1);
/// Estimates kept for selection.
const RECENT: usize = 64;

/// What to do with a received sensor sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// Answer it. `restarted`: the plant restarted (from this run): start the controller
    /// afresh first.
    Use {
        restarted: Option<u32>,
    },
    /// The plant republished the step it waits at.
    Repeat,
    Drop,
}

/// The estimate a step uses, or how long to wait for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Selection {
    Ready(Option<Estimate>),
    /// Not here yet: look again by this instant at the latest (after receiving estimates).
    Wait {
        until: Instant,
    },
}

/// Something the node should say in its log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// The plant restarted: run `old` gave way to `new` at step `seq`.
    PlantRestarted { old: u32, new: u32, seq: u64 },
    /// No Estimate(`want`) within [`ESTIMATE_WAIT`]: stepping without the observer.
    ObserverLost { want: u64, step: u64 },
    /// Estimates are back at `step`.
    ObserverBack { step: u64 },
}

/// The controller's view of what it received.
#[derive(Debug, Clone)]
pub struct Inbox {
    delay: u64,
    runs: Runs,
    pub sensor_order: StreamOrder,
    pub estimate_order: StreamOrder,
    recent: VecDeque<Estimate>,
    observer_lost: Option<u64>,
    notices: Vec<Notice>,
    /// Samples dropped as stale (runs not followed, or replaced by a newer one).
    pub stale: u64,
    pub plant_restarts: u64,
    /// Steps taken without Estimate(k − d).
    pub missing_estimates: u64,
}

impl Inbox {
    /// An inbox for a controller that uses Estimate(k − `estimate_delay_steps`) in lockstep.
    pub fn new(estimate_delay_steps: u32) -> Inbox {
        Inbox {
            delay: u64::from(estimate_delay_steps),
            runs: Runs::new(),
            sensor_order: StreamOrder::new(),
            estimate_order: StreamOrder::new(),
            recent: VecDeque::with_capacity(RECENT),
            observer_lost: None,
            notices: Vec::new(),
            stale: 0,
            plant_restarts: 0,
            missing_estimates: 0,
        }
    }

    /// The run being controlled.
    pub fn run(&self) -> Option<u32> {
        self.runs.current()
    }

    /// Files a sensor sample by run and order.
    pub fn admit(&mut self, s: &Sensors) -> Admit {
        let epoch = s.header.epoch;
        let mut restarted = None;
        match self.runs.follow(epoch) {
            Run::NotFollowed => {
                self.stale += 1;
                return Admit::Drop;
            }
            Run::Same => {}
            Run::Started { previous } => {
                if let Some(old) = previous {
                    self.plant_restarts += 1;
                    self.notices.push(Notice::PlantRestarted {
                        old,
                        new: epoch,
                        seq: s.header.seq,
                    });
                    self.observer_lost = None;
                    self.estimate_order.forget();
                    restarted = Some(old);
                }
                // Nothing cached from another run may answer this one (estimates of this run
                // that came before its first sample stay).
                self.recent.retain(|e| e.header.epoch == epoch);
                self.sensor_order.forget();
            }
        }
        match self.sensor_order.arrive(&s.header) {
            Arrival::Late => Admit::Drop,
            Arrival::Repeat => Admit::Repeat,
            Arrival::NewRun | Arrival::Next { .. } => Admit::Use { restarted },
        }
    }

    /// Keeps an estimate that is next in its stream; a late or repeated one is dropped.
    pub fn remember(&mut self, e: Estimate) {
        if !matches!(
            self.estimate_order.arrive(&e.header),
            Arrival::NewRun | Arrival::Next { .. }
        ) {
            return;
        }
        if self.recent.len() == RECENT {
            self.recent.pop_front();
        }
        self.recent.push_back(e);
    }

    /// Realtime: the newest estimate of the run.
    pub fn newest_estimate(&self) -> Option<Estimate> {
        self.recent
            .back()
            .copied()
            .filter(|e| Some(e.header.epoch) == self.runs.current())
    }

    /// Lockstep: the estimate step `seq` uses (`dob`: the controller compensates), waited
    /// for since `since`; `now` is the clock.
    pub fn estimate_for(&mut self, seq: u64, dob: bool, since: Instant, now: Instant) -> Selection {
        if !dob || seq < self.delay {
            return Selection::Ready(None);
        }
        let want = seq - self.delay;
        let epoch = self.runs.current().unwrap_or(0);
        let newer_than = |recent: &VecDeque<Estimate>, seq: u64| {
            recent
                .iter()
                .any(|e| e.header.epoch == epoch && e.header.seq > seq)
        };
        if let Some(lost) = self.observer_lost {
            // Back as soon as an estimate at least as new as the one that never came arrives
            // (only a live observer sends it); never wait meanwhile.
            if newer_than(&self.recent, lost) || self.has(epoch, lost) {
                self.observer_lost = None;
                self.notices.push(Notice::ObserverBack { step: seq });
            } else {
                self.missing_estimates += 1;
                return Selection::Ready(None);
            }
        }
        if let Some(e) = self
            .recent
            .iter()
            .rev()
            .find(|e| e.header.seq == want && e.header.epoch == epoch)
        {
            return Selection::Ready(Some(*e));
        }
        // The observer publishes in step order: a newer estimate here means this one was
        // lost (if it comes after all, it is late and dropped).
        if newer_than(&self.recent, want) {
            self.missing_estimates += 1;
            return Selection::Ready(None);
        }
        let until = since + ESTIMATE_WAIT;
        if now >= until {
            self.missing_estimates += 1;
            self.observer_lost = Some(want);
            self.notices.push(Notice::ObserverLost { want, step: seq });
            return Selection::Ready(None);
        }
        Selection::Wait { until }
    }

    fn has(&self, epoch: u32, seq: u64) -> bool {
        self.recent
            .iter()
            .any(|e| e.header.epoch == epoch && e.header.seq == seq)
    }

    /// A reset into run `epoch` (None: the next run seen): nothing received counts any more.
    pub fn reset(&mut self, epoch: Option<u32>) {
        self.recent.clear();
        self.observer_lost = None;
        self.runs.reset(epoch);
        self.sensor_order.forget();
        self.estimate_order.forget();
    }

    /// What happened since the last call, for the log.
    pub fn notices(&mut self) -> std::vec::Drain<'_, Notice> {
        self.notices.drain(..)
    }
}

/// How long a starting controller waits for the token of another controller that does not
/// answer to go: a controller killed with SIGKILL over QUIC leaves no reset on the link, and
/// the router drops its token only when its lease (Zenoh's default 10 s) runs out.
pub const STALE_PEER_GRACE: Duration = Duration::from_secs(15);

/// What a starting controller does about the other controllers of its robot it sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peers {
    /// None alive: start.
    Start,
    /// Alive by their token but not answering (killed, their link not yet timed out, or
    /// hung): wait for the token to go.
    Wait,
    /// One answers (a controller runs), or a silent one's token outlived the grace: refuse,
    /// one controller per plant.
    Refuse,
}

/// The start-up rule: `alive` tokens of other controllers, whether one of them `answers` its
/// status, after `waited` since the check began.
pub fn peers(alive: usize, answers: bool, waited: Duration) -> Peers {
    match (alive, answers) {
        (0, _) => Peers::Start,
        (_, true) => Peers::Refuse,
        _ if waited < STALE_PEER_GRACE => Peers::Wait,
        _ => Peers::Refuse,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    fn sensors(epoch: u32, seq: u64) -> Sensors {
        Sensors {
            header: Header::new(seq, 0).in_epoch(epoch),
            encoder_counts: [0, 0],
            psd_counts: [0, 0],
            applied_current_a: [0.0, 0.0],
            flags: 0,
        }
    }

    fn estimate(epoch: u32, seq: u64) -> Estimate {
        Estimate {
            header: Header::new(seq, 0).in_epoch(epoch),
            valid: true,
            joint_disturbance_nm: [0.0, 0.0],
            task_disturbance_n: [0.0, 0.0],
        }
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn use_() -> Admit {
        Admit::Use { restarted: None }
    }

    #[test]
    fn samples_are_admitted_in_order_repeats_answered_late_ones_dropped() {
        let mut inbox = Inbox::new(1);
        inbox.reset(Some(4));
        assert_eq!(
            inbox.admit(&sensors(3, 0)),
            Admit::Drop,
            "a run not announced"
        );
        assert_eq!(inbox.stale, 1);
        assert_eq!(inbox.admit(&sensors(4, 0)), use_());
        assert_eq!(inbox.admit(&sensors(4, 1)), use_());
        assert_eq!(inbox.admit(&sensors(4, 1)), Admit::Repeat);
        assert_eq!(inbox.admit(&sensors(4, 0)), Admit::Drop);
        assert_eq!(inbox.sensor_order.late, 1);
    }

    #[test]
    fn a_run_no_reset_announced_is_a_plant_restart() {
        let mut inbox = Inbox::new(1);
        assert_eq!(inbox.admit(&sensors(4, 0)), use_());
        inbox.remember(estimate(4, 0));
        assert_eq!(
            inbox.admit(&sensors(8, 0)),
            Admit::Use { restarted: Some(4) }
        );
        assert_eq!(inbox.plant_restarts, 1);
        assert_eq!(
            inbox.notices().collect::<Vec<_>>(),
            [Notice::PlantRestarted {
                old: 4,
                new: 8,
                seq: 0
            }]
        );
        assert_eq!(
            inbox.newest_estimate(),
            None,
            "nothing of the old run answers"
        );
        assert_eq!(
            inbox.admit(&sensors(4, 1)),
            Admit::Drop,
            "the old run is stale"
        );
    }

    #[test]
    fn lockstep_uses_the_estimate_d_steps_back_and_waits_for_it() {
        let t0 = Instant::now();
        let mut inbox = Inbox::new(1);
        inbox.admit(&sensors(4, 0));
        assert_eq!(
            inbox.estimate_for(0, true, t0, t0),
            Selection::Ready(None),
            "k < d"
        );
        assert_eq!(
            inbox.estimate_for(5, false, t0, t0),
            Selection::Ready(None),
            "no DOB"
        );
        assert_eq!(
            inbox.estimate_for(1, true, t0, t0 + ms(10)),
            Selection::Wait {
                until: t0 + ESTIMATE_WAIT
            }
        );
        inbox.remember(estimate(4, 0));
        assert_eq!(
            inbox.estimate_for(1, true, t0, t0 + ms(20)),
            Selection::Ready(Some(estimate(4, 0)))
        );
        assert_eq!(inbox.missing_estimates, 0);
    }

    #[test]
    fn a_newer_estimate_first_means_the_wanted_one_was_lost() {
        let t0 = Instant::now();
        let mut inbox = Inbox::new(1);
        inbox.admit(&sensors(4, 0));
        inbox.remember(estimate(4, 3));
        assert_eq!(inbox.estimate_for(3, true, t0, t0), Selection::Ready(None));
        assert_eq!(inbox.missing_estimates, 1);
        // Late after all: dropped, never used.
        inbox.remember(estimate(4, 2));
        assert_eq!(inbox.estimate_order.late, 1);
    }

    #[test]
    fn a_dead_observer_is_waited_for_once_then_never_until_it_is_back() {
        let t0 = Instant::now();
        let mut inbox = Inbox::new(1);
        inbox.admit(&sensors(4, 0));
        inbox.remember(estimate(4, 0));
        assert!(matches!(
            inbox.estimate_for(2, true, t0, t0 + ms(999)),
            Selection::Wait { .. }
        ));
        assert_eq!(
            inbox.estimate_for(2, true, t0, t0 + ESTIMATE_WAIT),
            Selection::Ready(None)
        );
        assert_eq!(
            inbox.notices().collect::<Vec<_>>(),
            [Notice::ObserverLost { want: 1, step: 2 }]
        );
        // Lost: the following steps do not wait.
        let t1 = t0 + ms(1500);
        for k in 3..10 {
            assert_eq!(
                inbox.estimate_for(k, true, t1, t1),
                Selection::Ready(None),
                "k {k}"
            );
        }
        assert_eq!(inbox.missing_estimates, 8);
        // Back: an estimate at least as new as the missing one.
        inbox.remember(estimate(4, 9));
        assert_eq!(
            inbox.estimate_for(10, true, t1, t1),
            Selection::Ready(Some(estimate(4, 9)))
        );
        assert_eq!(
            inbox.notices().collect::<Vec<_>>(),
            [Notice::ObserverBack { step: 10 }]
        );
    }

    #[test]
    fn realtime_answers_each_sample_in_order_with_the_newest_estimate() {
        let mut inbox = Inbox::new(1);
        assert_eq!(inbox.admit(&sensors(4, 0)), use_());
        assert_eq!(inbox.admit(&sensors(4, 2)), use_());
        assert_eq!(
            inbox.admit(&sensors(4, 1)),
            Admit::Drop,
            "1 came after 2: late"
        );
        inbox.remember(estimate(4, 0));
        inbox.remember(estimate(4, 1));
        assert_eq!(inbox.newest_estimate(), Some(estimate(4, 1)));
    }

    #[test]
    fn a_reset_forgets_what_was_received() {
        let mut inbox = Inbox::new(1);
        inbox.admit(&sensors(4, 5));
        inbox.remember(estimate(4, 4));
        inbox.reset(Some(6));
        assert_eq!(inbox.newest_estimate(), None);
        assert_eq!(inbox.admit(&sensors(6, 0)), use_());
    }

    #[test]
    fn a_controller_refuses_a_live_peer_at_once_and_waits_out_a_dead_ones_token() {
        let ms = Duration::from_millis;
        assert_eq!(peers(0, false, ms(0)), Peers::Start);
        assert_eq!(peers(1, true, ms(0)), Peers::Refuse);
        assert_eq!(peers(1, false, ms(0)), Peers::Wait);
        assert_eq!(peers(1, false, STALE_PEER_GRACE - ms(1)), Peers::Wait);
        assert_eq!(peers(1, false, STALE_PEER_GRACE), Peers::Refuse);
        // A silent one that answers later is a live one.
        assert_eq!(peers(1, true, ms(5000)), Peers::Refuse);
    }
}
