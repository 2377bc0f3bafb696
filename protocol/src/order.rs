//! Where a sample stands in its stream: the next one, a repeat, or late. Every node runs its
//! received streams through a [`StreamOrder`], so that a late (reordered) sample is never used
//! and losses and reorderings are counted for the stats.

use crate::Header;

/// How a sample relates to the newest one seen on its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// The first sample of the stream or of another run (epoch): nothing before it counts.
    NewRun,
    /// Newer than any before; `lost` step indices were never seen in between.
    Next { lost: u64 },
    /// The newest step again (the plant republishes Sensors(k) while it waits).
    Repeat,
    /// Older than one already seen: it came late (reordered or delayed) and is not used.
    Late,
}

/// The newest (epoch, step) of one stream and the counts of what arrived out of turn.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamOrder {
    newest: Option<(u32, u64)>,
    /// Step indices skipped over (lost on the way, or never sent).
    pub lost: u64,
    /// Samples older than the newest seen.
    pub late: u64,
    /// The newest step received again.
    pub repeats: u64,
}

impl StreamOrder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Files a sample. Callers filter out runs they do not follow before.
    pub fn arrive(&mut self, header: &Header) -> Arrival {
        match self.newest {
            Some((epoch, newest)) if epoch == header.epoch => {
                if header.seq > newest {
                    let lost = header.seq - newest - 1;
                    self.lost += lost;
                    self.newest = Some((epoch, header.seq));
                    Arrival::Next { lost }
                } else if header.seq == newest {
                    self.repeats += 1;
                    Arrival::Repeat
                } else {
                    self.late += 1;
                    Arrival::Late
                }
            }
            _ => {
                self.newest = Some((header.epoch, header.seq));
                Arrival::NewRun
            }
        }
    }

    /// The newest (epoch, step) seen.
    pub fn newest(&self) -> Option<(u32, u64)> {
        self.newest
    }

    /// Forgets the newest sample (a reset starts a new run); the counts stay.
    pub fn forget(&mut self) {
        self.newest = None;
    }
}

/// Runs (epochs) left behind whose late samples are still recognised.
const LEFT_RUNS: usize = 8;

/// What [`Runs::follow`] decided for a sample's run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Run {
    /// The run being followed.
    Same,
    /// A run starts: the first one seen, the one a reset announced, or (`previous` set and no
    /// reset pending) a plant that restarted unannounced.
    Started { previous: Option<u32> },
    /// Another run than a pending reset announced, or one left behind: stale.
    NotFollowed,
}

/// Which run (epoch) a node follows: the one a reset announced until it begins, then the
/// current one. A run left behind is never returned to, so its late samples are stale.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Runs {
    current: Option<u32>,
    pinned: Option<u32>,
    left: std::collections::VecDeque<u32>,
}

impl Runs {
    pub fn new() -> Self {
        Self::default()
    }

    /// Files the run of a received sample.
    pub fn follow(&mut self, epoch: u32) -> Run {
        match self.pinned {
            Some(p) if p != epoch => return Run::NotFollowed,
            Some(_) => {
                self.pinned = None;
                if self.current == Some(epoch) {
                    return Run::Started { previous: None };
                }
            }
            None if self.left.contains(&epoch) => return Run::NotFollowed,
            None => {}
        }
        if self.current == Some(epoch) {
            return Run::Same;
        }
        let previous = self.current.replace(epoch);
        if let Some(old) = previous {
            self.leave(old);
        }
        Run::Started { previous }
    }

    /// The run followed, if any.
    pub fn current(&self) -> Option<u32> {
        self.current
    }

    /// A reset announced `epoch` (None: whichever run comes next, the current one included).
    /// The run replaced is left behind, unless the reset announces that same run again.
    pub fn reset(&mut self, epoch: Option<u32>) {
        if let (Some(old), Some(new)) = (self.current, epoch) {
            if old != new {
                self.leave(old);
            }
        }
        if let Some(new) = epoch {
            self.left.retain(|e| *e != new);
        }
        self.pinned = epoch;
        self.current = epoch;
    }

    fn leave(&mut self, epoch: u32) {
        if self.left.len() == LEFT_RUNS {
            self.left.pop_front();
        }
        self.left.push_back(epoch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_follow_resets_and_restarts_and_never_go_back() {
        let mut runs = Runs::new();
        assert_eq!(runs.follow(7), Run::Started { previous: None });
        assert_eq!(runs.follow(7), Run::Same);
        // A reset announces run 9: run 7 is left, run 8 is not followed until 9 began.
        runs.reset(Some(9));
        assert_eq!(runs.follow(7), Run::NotFollowed);
        assert_eq!(runs.follow(8), Run::NotFollowed);
        assert_eq!(runs.follow(9), Run::Started { previous: None });
        assert_eq!(runs.follow(9), Run::Same);
        // A plant restarted unannounced (run 3): a start, with the run it replaces.
        assert_eq!(runs.follow(3), Run::Started { previous: Some(9) });
        // Late samples of runs left behind are never followed again.
        assert_eq!(runs.follow(9), Run::NotFollowed);
        assert_eq!(runs.follow(7), Run::NotFollowed);
        assert_eq!(runs.current(), Some(3));
        // A reset without a run: whichever comes next, the current one included.
        runs.reset(None);
        assert_eq!(runs.follow(3), Run::Started { previous: None });
        assert_eq!(runs.follow(3), Run::Same);
        // A reset announcing the current run again, or a run left long ago: followed.
        runs.reset(Some(3));
        assert_eq!(runs.follow(3), Run::Started { previous: None });
        assert_eq!(runs.follow(3), Run::Same);
        runs.reset(Some(7));
        assert_eq!(runs.follow(7), Run::Started { previous: None });
        assert_eq!(runs.follow(7), Run::Same);
        assert_eq!(runs.follow(3), Run::NotFollowed);
    }

    fn at(epoch: u32, seq: u64) -> Header {
        Header::new(seq, 0).in_epoch(epoch)
    }

    #[test]
    fn next_repeat_late_and_new_runs() {
        let mut o = StreamOrder::new();
        assert_eq!(o.arrive(&at(1, 0)), Arrival::NewRun);
        assert_eq!(o.arrive(&at(1, 1)), Arrival::Next { lost: 0 });
        assert_eq!(o.arrive(&at(1, 1)), Arrival::Repeat);
        assert_eq!(o.arrive(&at(1, 4)), Arrival::Next { lost: 2 });
        assert_eq!(o.arrive(&at(1, 3)), Arrival::Late);
        assert_eq!(o.arrive(&at(1, 2)), Arrival::Late);
        assert_eq!(o.arrive(&at(1, 5)), Arrival::Next { lost: 0 });
        assert_eq!(o.arrive(&at(2, 0)), Arrival::NewRun);
        assert_eq!(o.arrive(&at(2, 1)), Arrival::Next { lost: 0 });
        assert_eq!((o.lost, o.late, o.repeats), (2, 2, 1));
        assert_eq!(o.newest(), Some((2, 1)));
        o.forget();
        assert_eq!(o.arrive(&at(2, 0)), Arrival::NewRun);
    }
}
