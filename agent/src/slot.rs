//! One node's life under a host agent, sans-I/O: whether and when it is started again after it
//! ended, by its manifest policy. The clock is an argument (`now`), never read here.

use std::time::{Duration, Instant};

use panto_protocol::{NodeRun, RunState};

use crate::policy::{Policy, Restart};

/// How a node's process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// Status 0: it stopped on its own (a node does so on SIGTERM).
    Clean,
    /// Anything else (a non-zero status, a signal, a start that failed), said in words.
    Failed(String),
}

/// The agent's record of one node.
#[derive(Debug, Clone)]
pub struct Slot {
    pub node: String,
    pub policy: Policy,
    state: RunState,
    pid: Option<u32>,
    /// When the current (or last) process started.
    started: Option<Instant>,
    /// When a restarting node is due.
    due: Option<Instant>,
    restarts: u32,
    /// Failures since it last ran for [`Policy::STABLE_S`].
    in_a_row: u32,
    last_exit: String,
}

impl Slot {
    /// A node about to be started for the first time.
    pub fn new(node: &str, policy: Policy) -> Slot {
        Slot {
            node: node.to_string(),
            policy,
            state: RunState::Restarting,
            pid: None,
            started: None,
            due: None,
            restarts: 0,
            in_a_row: 0,
            last_exit: String::new(),
        }
    }

    pub fn state(&self) -> RunState {
        self.state
    }

    pub fn pid(&self) -> Option<u32> {
        self.pid
    }

    /// Its process was started at `now`.
    pub fn started(&mut self, pid: u32, now: Instant) {
        if self.started.is_some() {
            self.restarts += 1;
        }
        self.state = RunState::Running;
        self.pid = Some(pid);
        self.started = Some(now);
        self.due = None;
    }

    /// Its process ended at `now` without being asked to: by the policy it is due again
    /// after its back-off, or stays down.
    pub fn ended(&mut self, exit: Exit, now: Instant) {
        let ran = self
            .started
            .map_or(Duration::ZERO, |t| now.saturating_duration_since(t));
        if ran.as_secs_f64() >= Policy::STABLE_S {
            self.in_a_row = 0;
        }
        self.pid = None;
        self.last_exit = match &exit {
            Exit::Clean => "exit status: 0".to_string(),
            Exit::Failed(how) => how.clone(),
        };
        let Exit::Failed(_) = exit else {
            self.state = RunState::Exited;
            return;
        };
        match self.policy.restart {
            Restart::Never => self.state = RunState::Exited,
            Restart::OnFailure if self.in_a_row >= self.policy.limit => {
                self.state = RunState::GaveUp;
            }
            Restart::OnFailure => {
                self.in_a_row += 1;
                self.state = RunState::Restarting;
                self.due = Some(now + self.backoff());
            }
        }
    }

    /// The wait before the next restart: the policy's back-off, doubled for each failure in a
    /// row after the first, capped.
    fn backoff(&self) -> Duration {
        let doublings = self.in_a_row.saturating_sub(1).min(16);
        let s = self.policy.backoff_s * f64::from(1u32 << doublings);
        Duration::from_secs_f64(s.clamp(0.0, Policy::MAX_BACKOFF_S))
    }

    /// Stopped on request (its process is gone). A node that had already ended for good
    /// keeps saying how ([`RunState::Exited`], [`RunState::GaveUp`]).
    pub fn stopped(&mut self) {
        if !matches!(self.state, RunState::Exited | RunState::GaveUp) {
            self.state = RunState::Stopped;
        }
        self.pid = None;
        self.due = None;
    }

    /// Started afresh by a new launch of the same part: failures in a row count again from
    /// zero, and that start is not a restart.
    pub fn relaunch(&mut self) {
        self.state = RunState::Restarting;
        self.due = None;
        self.in_a_row = 0;
        self.started = None;
    }

    /// Due to be started at `now`: never started yet, or restarting and its back-off passed.
    pub fn is_due(&self, now: Instant) -> bool {
        self.state == RunState::Restarting && self.due.is_none_or(|due| due <= now)
    }

    /// When this slot next needs the agent (a restart's due time).
    pub fn wake_at(&self) -> Option<Instant> {
        match self.state {
            RunState::Restarting => self.due,
            _ => None,
        }
    }

    /// The status row.
    pub fn run(&self) -> NodeRun {
        NodeRun {
            node: self.node.clone(),
            pid: self.pid,
            state: self.state,
            restart: self.policy.restart.name().to_string(),
            restarts: self.restarts,
            last_exit: self.last_exit.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_failure(limit: u32, backoff_s: f64) -> Policy {
        Policy {
            restart: Restart::OnFailure,
            limit,
            backoff_s,
        }
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn killed() -> Exit {
        Exit::Failed("signal: 9 (SIGKILL)".into())
    }

    #[test]
    fn a_new_slot_is_due_at_once_and_runs_once_started() {
        let t0 = Instant::now();
        let mut slot = Slot::new("controller", Policy::default());
        assert!(slot.is_due(t0));
        slot.started(41, t0);
        assert_eq!(slot.state(), RunState::Running);
        assert!(!slot.is_due(ms(t0, 10_000)));
        let row = slot.run();
        assert_eq!(
            (row.pid, row.restarts, row.restart.as_str()),
            (Some(41), 0, "never")
        );
    }

    #[test]
    fn never_stays_down_and_says_how_it_ended() {
        let t0 = Instant::now();
        let mut slot = Slot::new("observer", Policy::default());
        slot.started(7, t0);
        slot.ended(killed(), ms(t0, 500));
        assert_eq!(slot.state(), RunState::Exited);
        // A stop afterwards does not hide how it ended.
        slot.stopped();
        assert_eq!(slot.state(), RunState::Exited);
        assert!(!slot.is_due(ms(t0, 3_600_000)));
        assert_eq!(slot.wake_at(), None);
        let row = slot.run();
        assert_eq!(row.pid, None);
        assert_eq!(row.last_exit, "signal: 9 (SIGKILL)");
    }

    #[test]
    fn on_failure_restarts_after_a_doubling_backoff_then_gives_up() {
        let t0 = Instant::now();
        let mut slot = Slot::new("controller", on_failure(3, 0.5));
        slot.started(1, t0);
        let mut now = ms(t0, 100);
        let mut waits = Vec::new();
        for pid in 2..5 {
            slot.ended(killed(), now);
            assert_eq!(slot.state(), RunState::Restarting);
            let due = slot.wake_at().unwrap();
            waits.push(due.duration_since(now).as_millis());
            assert!(!slot.is_due(due - Duration::from_millis(1)));
            assert!(slot.is_due(due));
            slot.started(pid, due);
            now = due + Duration::from_millis(100);
        }
        assert_eq!(waits, [500, 1000, 2000]);
        assert_eq!(slot.run().restarts, 3);
        // A fourth failure in a row is beyond the limit.
        slot.ended(killed(), now);
        assert_eq!(slot.state(), RunState::GaveUp);
        assert!(!slot.is_due(now + Duration::from_secs(3600)));
    }

    #[test]
    fn a_long_run_starts_the_count_again_and_a_clean_exit_is_not_a_failure() {
        let t0 = Instant::now();
        let mut slot = Slot::new("plant-sim", on_failure(1, 1.0));
        slot.started(1, t0);
        slot.ended(killed(), ms(t0, 10));
        let due = slot.wake_at().unwrap();
        slot.started(2, due);
        // Ran a minute: this failure is the first of a new series, with the first back-off.
        let later = due + Duration::from_secs_f64(Policy::STABLE_S);
        slot.ended(Exit::Failed("exit status: 1".into()), later);
        assert_eq!(slot.state(), RunState::Restarting);
        assert_eq!(
            slot.wake_at().unwrap().duration_since(later),
            Duration::from_secs(1)
        );
        slot.started(3, later + Duration::from_secs(1));
        slot.ended(Exit::Clean, later + Duration::from_secs(2));
        assert_eq!(slot.state(), RunState::Exited);
        assert_eq!(slot.run().last_exit, "exit status: 0");
    }

    #[test]
    fn a_stop_or_a_relaunch_resets_what_is_due() {
        let t0 = Instant::now();
        let mut slot = Slot::new("controller", on_failure(0, 1.0));
        slot.started(1, t0);
        slot.ended(killed(), ms(t0, 10));
        assert_eq!(slot.state(), RunState::GaveUp, "limit 0: no restart at all");
        slot.relaunch();
        assert!(slot.is_due(ms(t0, 20)));
        slot.started(2, ms(t0, 20));
        assert_eq!(slot.run().restarts, 0, "a relaunch is not a restart");
        slot.stopped();
        assert_eq!(slot.state(), RunState::Stopped);
        assert!(!slot.is_due(ms(t0, 10_000)));
    }
}
