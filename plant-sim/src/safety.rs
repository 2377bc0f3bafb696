//! The plant node's safety, without the bus or the wall clock: the realtime watchdog and the
//! command it holds, the lockstep step timeout, the controller-conflict brake, and the realtime
//! deadlines with their overruns. Time comes in as an argument (`now`), so every rule is
//! unit-tested with a mock clock in microseconds of real time; the node loop only reads the
//! clock, moves bytes and acts on what this decides.
//!
//! - **Watchdog** (realtime): the held command answers Sensors(seq); it is applied at step k
//!   while `k − seq < plant.watchdog_periods`, else zero torque. A trip is counted once per
//!   braking spell (and only after a command was held: a plant that never had one is not
//!   tripped).
//! - **Held command** (realtime): only a newer command of the current run replaces it; a late
//!   one never does, and while two controllers are alive none is held.
//! - **Step timeout** (lockstep): no command for `plant.step_timeout_s` of wall time while the
//!   mechanism moves: brake to rest, for at most [`BRAKE_LIMIT_S`] of simulated time, whether
//!   the controller is gone or alive but silent (hung, stopped with SIGSTOP, starved of
//!   estimates). A healthy run never waits that long for a command, so it stays deterministic.
//! - **A stop while moving** (lockstep): a controller that stops answering while the
//!   mechanism still moves may have been told to (`stop` mid-circle, whose meaning is zero
//!   current). The plant asks it ([`Silence::Ask`], at the first poll without a command and
//!   again before a brake); one that says it stopped gets what it asked for: the plant coasts
//!   to rest at zero current, which is no fault and counts no trip.
//! - **Conflict**: more than one controller alive: follow neither, brake to rest.

use std::time::{Duration, Instant};

use panto_model::Config;
use panto_protocol::{Arrival, Brake, BrakeReason, Command, MotionState, StreamOrder};

/// Longest the plant brakes on its own in lockstep, in simulated seconds.
pub const BRAKE_LIMIT_S: f64 = 5.0;

/// What the plant does at a realtime step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Apply this command.
    Step(Command),
    /// Zero torque; `tripped` when this step starts a watchdog trip (to be reported).
    Brake { tripped: bool },
}

/// What the lockstep plant does when a poll found no command for its step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Silence {
    /// Wait on: a command may still come, or the mechanism is at rest (a silent controller
    /// has ended its motion, and simulated time stands still).
    Wait,
    /// Moving, a controller alive: ask it whether it stopped ([`asks_for_zero_current`]); if
    /// it did, coast to rest at zero current, else wait on. Once per step.
    Ask,
    /// Brake to rest (a trip). For [`BrakeReason::ControllerSilent`] the node asks once more
    /// first, in case the controller was stopped after the first question.
    Brake(BrakeReason),
}

/// True when the controller's motion state asks for zero current: stopped. At a circle's end
/// (`Done`) it holds its last point instead (realtime: its PD answers every sample), so a
/// plant still moving then is not coasted on its behalf; lockstep time stands still.
pub fn asks_for_zero_current(motion: MotionState) -> bool {
    matches!(motion, MotionState::Stopped)
}

/// A change in how many controllers are alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Conflict {
    /// A second controller appeared: following neither.
    Began,
    /// One controller again: following its commands.
    Ended,
}

/// The safety state of one plant node.
#[derive(Debug, Clone)]
pub struct Safety {
    watchdog_periods: u64,
    step_timeout: Duration,
    period_s: f64,
    held: Option<Command>,
    order: StreamOrder,
    braking: bool,
    conflict: bool,
    last_step: Instant,
    /// The step whose silent controller was asked whether it stopped.
    asked: Option<u64>,
    /// Times the watchdog (realtime) or the step timeout (lockstep) cut the torque.
    pub watchdog_trips: u64,
    /// Times a second controller appeared.
    pub controller_conflicts: u64,
    /// Commands dropped: of another run, replaced before use, or sent during a conflict.
    pub stale: u64,
    /// The last time the torque was cut on the plant's own decision.
    pub last_brake: Option<Brake>,
}

impl Safety {
    pub fn new(config: &Config, now: Instant) -> Safety {
        Safety {
            watchdog_periods: u64::from(config.plant.watchdog_periods),
            step_timeout: Duration::from_secs_f64(config.plant.step_timeout_s),
            period_s: config.control.period_s(),
            held: None,
            order: StreamOrder::new(),
            braking: false,
            conflict: false,
            last_step: now,
            asked: None,
            watchdog_trips: 0,
            controller_conflicts: 0,
            stale: 0,
            last_brake: None,
        }
    }

    /// A reset into a new run: nothing held, nothing braking, the step timeout from now.
    pub fn reset(&mut self, now: Instant) {
        self.held = None;
        self.braking = false;
        self.last_step = now;
        self.asked = None;
        self.order.forget();
    }

    /// Realtime: files a received command of run `epoch` (the plant's). True when it is the
    /// newest of its run (its latency counts), whether or not it is held.
    pub fn take_command(&mut self, epoch: u32, command: Command) -> bool {
        if command.header.epoch != epoch {
            self.stale += 1;
            return false;
        }
        match self.order.arrive(&command.header) {
            Arrival::NewRun | Arrival::Next { .. } => {
                // Two controllers: nothing is held; else the newest replaces it.
                if self.conflict || self.held.replace(command).is_some() {
                    self.stale += 1;
                }
                true
            }
            // Late: never replaces a newer command.
            Arrival::Late | Arrival::Repeat => false,
        }
    }

    /// Realtime: what to do at step `k` of run `epoch`.
    pub fn realtime_step(&mut self, epoch: u32, k: u64) -> Action {
        // A command answers Sensors(seq); it is fresh while k − seq < watchdog.
        match self.held {
            Some(c)
                if c.header.epoch == epoch
                    && c.header.seq <= k
                    && k - c.header.seq < self.watchdog_periods =>
            {
                self.braking = false;
                Action::Step(c)
            }
            _ => {
                let tripped = !self.braking && self.held.is_some();
                if tripped {
                    self.watchdog_trips += 1;
                    self.last_brake = Some(Brake {
                        step: k,
                        reason: BrakeReason::Watchdog,
                    });
                }
                self.braking = true;
                Action::Brake { tripped }
            }
        }
    }

    /// Lockstep: the plant stepped on a command at `now`.
    pub fn stepped(&mut self, now: Instant) {
        self.last_step = now;
    }

    /// Lockstep, a poll found no command for step `k`: what to do about it. At rest, a silent
    /// controller has ended its motion and simulated time stands still. Moving, a controller
    /// alive is asked (once per step) whether it stopped on purpose; no command for the
    /// step timeout brakes to rest, a live but silent controller treated like a dead one.
    pub fn silence(
        &mut self,
        now: Instant,
        k: u64,
        moving: bool,
        controllers_alive: usize,
    ) -> Silence {
        if !moving {
            return Silence::Wait;
        }
        if controllers_alive > 0 && self.asked != Some(k) {
            self.asked = Some(k);
            return Silence::Ask;
        }
        let timed_out = now.saturating_duration_since(self.last_step) >= self.step_timeout;
        match (timed_out, controllers_alive) {
            (false, _) => Silence::Wait,
            (true, 0) => Silence::Brake(BrakeReason::ControllerGone),
            (true, _) => Silence::Brake(BrakeReason::ControllerSilent),
        }
    }

    /// Lockstep: a brake to rest begins at step `k` (a trip is counted).
    pub fn braking_to_rest(&mut self, k: u64, reason: BrakeReason) {
        self.watchdog_trips += 1;
        self.last_brake = Some(Brake { step: k, reason });
    }

    /// The torque was cut at step `k` for `reason` by a rule outside this core (the e-stop, a
    /// drive fault): recorded as the last brake, not counted as a trip.
    pub fn note_brake(&mut self, k: u64, reason: BrakeReason) {
        self.last_brake = Some(Brake { step: k, reason });
    }

    /// Lockstep: a brake or a coast to rest ended at `now`; the step timeout counts from here.
    pub fn braked_to_rest(&mut self, now: Instant) {
        self.last_step = now;
    }

    /// Most steps of one brake to rest.
    pub fn brake_limit_steps(&self) -> u64 {
        (BRAKE_LIMIT_S / self.period_s).ceil() as u64
    }

    /// The number of controllers alive changed: a conflict begins or ends.
    pub fn controllers_alive(&mut self, alive: usize) -> Option<Conflict> {
        let conflict = alive > 1;
        let change = match (self.conflict, conflict) {
            (false, true) => {
                self.controller_conflicts += 1;
                Some(Conflict::Began)
            }
            (true, false) => Some(Conflict::Ended),
            _ => None,
        };
        self.conflict = conflict;
        if conflict {
            self.held = None;
        }
        change
    }

    /// More than one controller alive: no command is followed.
    pub fn conflict(&self) -> bool {
        self.conflict
    }

    /// Commands that came after a later one.
    pub fn commands_late(&self) -> u64 {
        self.order.late
    }
}

/// Absolute deadlines every period. A tick more than a whole period late is lost (an overrun)
/// and the schedule restarts from then, instead of stepping in a burst to catch up.
#[derive(Debug, Clone, Copy)]
pub struct Deadlines {
    period: Duration,
    next: Instant,
    /// Ticks lost.
    pub overruns: u64,
}

impl Deadlines {
    pub fn new(period: Duration, now: Instant) -> Deadlines {
        Deadlines {
            period,
            next: now + period,
            overruns: 0,
        }
    }

    /// After a step done at `now`: the instant to wait until before the next, or None when
    /// this tick was lost (the next step is due at once).
    pub fn after_step(&mut self, now: Instant) -> Option<Instant> {
        if now > self.next + self.period {
            self.overruns += 1;
            self.next = now + self.period;
            None
        } else {
            let until = self.next;
            self.next += self.period;
            Some(until)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    const EPOCH: u32 = 9;

    fn config() -> Config {
        let mut c = Config::default_config().unwrap();
        c.plant.watchdog_periods = 3;
        c.plant.step_timeout_s = 0.5;
        c
    }

    fn command(epoch: u32, seq: u64) -> Command {
        Command {
            header: Header::new(seq, 0).in_epoch(epoch),
            current_a: [0.1, -0.1],
            estimate_seq: None,
        }
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn the_watchdog_holds_a_command_for_its_periods_then_brakes_and_trips_once() {
        let t0 = Instant::now();
        let mut s = Safety::new(&config(), t0);
        assert_eq!(s.realtime_step(EPOCH, 0), Action::Brake { tripped: false });
        assert!(s.take_command(EPOCH, command(EPOCH, 0)));
        for k in 0..3 {
            assert_eq!(
                s.realtime_step(EPOCH, k),
                Action::Step(command(EPOCH, 0)),
                "k {k}"
            );
        }
        assert_eq!(s.realtime_step(EPOCH, 3), Action::Brake { tripped: true });
        assert_eq!(s.realtime_step(EPOCH, 4), Action::Brake { tripped: false });
        assert_eq!(s.watchdog_trips, 1);
        // A fresh command ends the braking spell; the next loss is a second trip.
        s.take_command(EPOCH, command(EPOCH, 5));
        assert!(matches!(s.realtime_step(EPOCH, 5), Action::Step(_)));
        assert_eq!(s.realtime_step(EPOCH, 8), Action::Brake { tripped: true });
        assert_eq!(s.watchdog_trips, 2);
    }

    #[test]
    fn a_late_command_never_replaces_a_newer_one_and_another_runs_is_stale() {
        let mut s = Safety::new(&config(), Instant::now());
        assert!(s.take_command(EPOCH, command(EPOCH, 4)));
        assert!(!s.take_command(EPOCH, command(EPOCH, 2)));
        assert_eq!(s.commands_late(), 1);
        assert_eq!(s.realtime_step(EPOCH, 4), Action::Step(command(EPOCH, 4)));
        assert!(!s.take_command(EPOCH, command(EPOCH + 1, 5)));
        assert_eq!(s.stale, 1);
        // A command from the future (a seq the plant has not reached) is not applied.
        s.take_command(EPOCH, command(EPOCH, 10));
        assert!(matches!(s.realtime_step(EPOCH, 6), Action::Brake { .. }));
    }

    #[test]
    fn two_controllers_hold_nothing_until_one_is_left() {
        let mut s = Safety::new(&config(), Instant::now());
        s.take_command(EPOCH, command(EPOCH, 0));
        assert_eq!(s.controllers_alive(1), None);
        assert_eq!(s.controllers_alive(2), Some(Conflict::Began));
        assert!(s.conflict());
        assert!(matches!(s.realtime_step(EPOCH, 0), Action::Brake { .. }));
        s.take_command(EPOCH, command(EPOCH, 1));
        assert!(matches!(s.realtime_step(EPOCH, 1), Action::Brake { .. }));
        assert_eq!(
            s.controllers_alive(2),
            None,
            "no second count while it lasts"
        );
        assert_eq!(s.controllers_alive(1), Some(Conflict::Ended));
        s.take_command(EPOCH, command(EPOCH, 2));
        assert!(matches!(s.realtime_step(EPOCH, 2), Action::Step(_)));
        assert_eq!(s.controller_conflicts, 1);
    }

    #[test]
    fn the_lockstep_step_timeout_brakes_a_moving_plant_whose_controller_is_gone_or_silent() {
        let t0 = Instant::now();
        let mut s = Safety::new(&config(), t0);
        s.stepped(t0 + ms(100));
        assert_eq!(
            s.silence(t0 + ms(599), 7, true, 0),
            Silence::Wait,
            "not yet 0.5 s"
        );
        assert_eq!(
            s.silence(t0 + ms(600), 7, true, 0),
            Silence::Brake(BrakeReason::ControllerGone),
            "no controller to ask"
        );
        assert_eq!(
            s.silence(t0 + ms(600), 7, false, 0),
            Silence::Wait,
            "at rest: nothing to brake"
        );
        assert_eq!(
            s.silence(t0 + ms(600), 7, false, 1),
            Silence::Wait,
            "at rest, a live controller ended its motion"
        );
        assert_eq!(
            s.silence(t0 + ms(600), 7, true, 1),
            Silence::Ask,
            "moving, a live controller is asked first"
        );
        assert_eq!(
            s.silence(t0 + ms(600), 7, true, 1),
            Silence::Brake(BrakeReason::ControllerSilent),
            "asked once: then a live but silent controller is treated like a dead one"
        );
        s.braking_to_rest(42, BrakeReason::ControllerSilent);
        s.braked_to_rest(t0 + ms(700));
        assert_eq!(s.watchdog_trips, 1);
        assert_eq!(
            s.last_brake,
            Some(Brake {
                step: 42,
                reason: BrakeReason::ControllerSilent
            })
        );
        assert_eq!(
            s.silence(t0 + ms(1100), 60, true, 0),
            Silence::Wait,
            "counts from the brake's end"
        );
        assert!(matches!(
            s.silence(t0 + ms(1200), 60, true, 0),
            Silence::Brake(_)
        ));
        // A reset restarts the timeout, and a step of the new run is asked about afresh.
        s.reset(t0 + ms(1200));
        assert_eq!(s.silence(t0 + ms(1300), 60, true, 0), Silence::Wait);
        assert_eq!(s.silence(t0 + ms(1300), 7, true, 1), Silence::Ask);
    }

    #[test]
    fn a_stopped_controller_is_asked_once_per_step_and_coasting_is_no_trip() {
        let t0 = Instant::now();
        let mut s = Safety::new(&config(), t0);
        s.stepped(t0);
        // The first poll of step 5 without a command asks; the next ones wait on.
        assert_eq!(s.silence(t0 + ms(20), 5, true, 1), Silence::Ask);
        assert_eq!(s.silence(t0 + ms(40), 5, true, 1), Silence::Wait);
        // The answer said it stopped: the node coasts to rest (steps 5..90), which
        // counts no trip, and the step timeout counts from the coast's end.
        assert!(asks_for_zero_current(MotionState::Stopped));
        for holds in [MotionState::Moving, MotionState::Holding, MotionState::Done] {
            assert!(
                !asks_for_zero_current(holds),
                "{holds:?} is no zero current"
            );
        }
        s.braked_to_rest(t0 + ms(60));
        assert_eq!(s.silence(t0 + ms(80), 90, false, 1), Silence::Wait);
        assert_eq!((s.watchdog_trips, s.last_brake), (0, None));
        // Moving again at a new step: asked again.
        assert_eq!(s.silence(t0 + ms(100), 91, true, 1), Silence::Ask);
    }

    #[test]
    fn the_brake_to_rest_is_bounded_in_simulated_time() {
        let s = Safety::new(&config(), Instant::now());
        let rate = config().control.rate_hz;
        assert_eq!(s.brake_limit_steps(), (BRAKE_LIMIT_S * rate).ceil() as u64);
    }

    #[test]
    fn a_tick_a_whole_period_late_is_an_overrun_and_the_schedule_restarts() {
        let t0 = Instant::now();
        let mut d = Deadlines::new(ms(1), t0);
        assert_eq!(
            d.after_step(t0 + Duration::from_micros(300)),
            Some(t0 + ms(1))
        );
        assert_eq!(
            d.after_step(t0 + Duration::from_micros(1500)),
            Some(t0 + ms(2))
        );
        // Next due at 3 ms: done at 4.5 ms is more than a period late.
        assert_eq!(d.after_step(t0 + Duration::from_micros(4500)), None);
        assert_eq!(d.overruns, 1);
        assert_eq!(
            d.after_step(t0 + Duration::from_micros(4600)),
            Some(t0 + Duration::from_micros(5500))
        );
    }
}
