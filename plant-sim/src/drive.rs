//! The drive interface: what the plant node asks of the hardware under it, in the spirit of
//! ros2_control's hardware interface. The node loop, its safety rules, stats, liveliness and
//! reset handling are the same for every drive; a drive only moves the mechanism and reads its
//! sensors.
//!
//! - **Lifecycle** ([`State`]): unconfigured → (configure: link up, states readable) inactive →
//!   (activate: power on, commands accepted) active; deactivate and cleanup go back, shutdown
//!   ends it, and a fault runs the error transition (back to unconfigured if the drive recovers,
//!   else finalized). Each hook may fail with a reason, which leaves the state as it was.
//!   [`Hardware`] enforces the order: a drive never sees a transition its state does not allow.
//! - **Each period**: [`Drive::write`] applies motor currents for one period (a simulator
//!   integrates it; a real drive sets them and the period passes on the node's deadline),
//!   [`Drive::read`] gives the encoder and PSD counts of now (a reading marked invalid when the
//!   sensor says so), [`Drive::brake`] and [`Drive::coast`] give zero torque (the first a
//!   brake, counted; the second what a controller's `stop` asks for), [`Drive::at_rest`],
//!   [`Drive::fault`], [`Drive::estop`] (an e-stop input of the drive's own) and the homing
//!   offsets added to the raw encoder counts.
//! - **E-stop**: pressed on the drive or on the node's own input, it latches: zero torque
//!   whatever the bus says, `ESTOP` in every sample, until a reset after it was released.
//!
//! [`SimDrive`] is the simulator behind the interface; [`MockDrive`] copies commands to states,
//! for tests. A real drive (CiA 402 over EtherCAT, say) implements [`Drive`] with
//! [`Drive::steps_on_demand`] false: it runs in realtime only (lockstep is for simulation).

use panto_model::Config;
use panto_protocol::{sensor_flags, BrakeReason, Command, Header, Sensors, Truth};

use crate::{Plant, PlantStats};

/// A lifecycle state of a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Built, link down: nothing readable.
    Unconfigured,
    /// Link up, states readable, power off: commands are not applied.
    Inactive,
    /// Power on: commands applied.
    Active,
    /// Shut down (or a fault it could not recover from): nothing more.
    Finalized,
}

/// A lifecycle transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    Configure,
    Activate,
    Deactivate,
    Cleanup,
    Shutdown,
    /// A fault: the drive tries to recover (to unconfigured) or is finalized.
    Error,
}

impl Transition {
    pub fn name(self) -> &'static str {
        match self {
            Transition::Configure => "configure",
            Transition::Activate => "activate",
            Transition::Deactivate => "deactivate",
            Transition::Cleanup => "cleanup",
            Transition::Shutdown => "shutdown",
            Transition::Error => "error",
        }
    }

    /// The state this transition leads to from `from` when its hook succeeds, None when it is
    /// not allowed from there.
    pub fn target(self, from: State) -> Option<State> {
        use State::*;
        match (self, from) {
            (Transition::Configure, Unconfigured) => Some(Inactive),
            (Transition::Activate, Inactive) => Some(Active),
            (Transition::Deactivate, Active) => Some(Inactive),
            (Transition::Cleanup, Inactive) => Some(Unconfigured),
            (Transition::Shutdown, Unconfigured | Inactive | Active) => Some(Finalized),
            (Transition::Error, Unconfigured | Inactive | Active) => Some(Unconfigured),
            _ => None,
        }
    }
}

/// A transition that did not happen.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DriveError {
    #[error("{}: not allowed from {from:?}", transition.name())]
    NotAllowed { transition: Transition, from: State },
    #[error("{}: {reason}", transition.name())]
    Failed {
        transition: Transition,
        reason: String,
    },
}

/// The sensors of one instant, as the drive reads them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// Encoder counts of motors 1 and 4 as the encoders give them (before the homing offsets).
    pub raw_encoder_counts: [i64; 2],
    /// PSD counts of the end effector, x and y.
    pub psd_counts: [i64; 2],
    /// Current the amplifier drove over the last period (after its own limit).
    pub applied_current_a: [f64; 2],
    /// [`sensor_flags`] the drive sets: `CURRENT_SATURATED`, `STEP_REFUSED`, `WATCHDOG_BRAKE`
    /// (a brake), `PSD_INVALID`, `ENCODER_INVALID`.
    pub flags: u32,
}

/// What a plant does each period, and its lifecycle hooks. Hooks return a reason on failure.
pub trait Drive {
    /// One word for logs ("sim", "mock", "ethercat").
    fn name(&self) -> &'static str;
    /// True when the drive's time is its periods (a simulator: each `write` is one period, so
    /// it can wait for commands in lockstep); false for hardware, which runs in realtime only.
    fn steps_on_demand(&self) -> bool;

    fn on_configure(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn on_activate(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn on_deactivate(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn on_cleanup(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn on_shutdown(&mut self) -> Result<(), String> {
        Ok(())
    }
    /// After a fault: Ok when the drive is back to unconfigured (a reset may bring it up).
    fn on_error(&mut self) -> Result<(), String> {
        Ok(())
    }

    /// The sensors now.
    fn read(&self) -> Reading;
    /// Applies `current_a` for one period (the amplifier clips it to its limit and says so).
    fn write(&mut self, current_a: [f64; 2]);
    /// Zero torque for one period as a brake (counted in `braked_steps`, flagged).
    fn brake(&mut self);
    /// Zero current for one period because the controller asked for it (no fault).
    fn coast(&mut self);
    /// True when no joint moves faster than the rest threshold.
    fn at_rest(&self) -> bool;
    /// A fault the drive reports (over-current, following error, link lost), None when healthy.
    fn fault(&self) -> Option<String> {
        None
    }
    /// The drive's own e-stop input: true while pressed.
    fn estop(&self) -> bool {
        false
    }
    /// Added to the raw encoder counts so that zero is the model's zero angle (homing).
    fn homing_offset_counts(&self) -> [i64; 2] {
        [0, 0]
    }
    /// The exact state, when the drive knows it (a simulator); hardware has none.
    fn truth(&self) -> Option<Truth> {
        None
    }
    /// The drive's counters.
    fn counters(&self) -> PlantStats;
    /// A new run at rest at `position_m` (None: where it is) with noise seed `seed`. Hardware
    /// cannot be moved by a reset: it refuses a position other than None.
    fn restart(&mut self, position_m: Option<[f64; 2]>, seed: u64) -> Result<(), String> {
        let _ = seed;
        match position_m {
            None => Ok(()),
            Some(_) => Err("a hardware drive cannot be moved by a reset".into()),
        }
    }
}

/// What [`Hardware::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stepped {
    /// The command's currents were applied.
    Followed,
    /// Zero torque instead, for this reason.
    Braked(BrakeReason),
}

/// A drive under its lifecycle, with the run it is in, its step index and the e-stop latch:
/// the part of the plant node every drive shares, without the bus or the clock.
#[derive(Debug)]
pub struct Hardware<D> {
    drive: D,
    state: State,
    period_s: f64,
    k: u64,
    epoch: u32,
    estop_latched: bool,
    /// The last fault reported, until a reset brings the drive up again.
    fault: Option<String>,
    /// The last reading taken while the drive was readable.
    last: Reading,
}

impl<D: Drive> Hardware<D> {
    /// `drive`, configured and activated, at step 0 of run `epoch`.
    pub fn bring_up(drive: D, period_s: f64, epoch: u32) -> Result<Hardware<D>, DriveError> {
        // Nothing is read before the link is up (configure reads the first sample).
        let last = Reading::default();
        let mut hw = Hardware {
            drive,
            state: State::Unconfigured,
            period_s,
            k: 0,
            epoch,
            estop_latched: false,
            fault: None,
            last,
        };
        hw.transition(Transition::Configure)?;
        hw.transition(Transition::Activate)?;
        Ok(hw)
    }

    /// Runs `transition`'s hook if the state allows it; the state changes only when it succeeds
    /// (an error transition whose hook fails finalizes the drive).
    pub fn transition(&mut self, transition: Transition) -> Result<State, DriveError> {
        let from = self.state;
        let to = transition
            .target(from)
            .ok_or(DriveError::NotAllowed { transition, from })?;
        let d = &mut self.drive;
        let outcome = match transition {
            Transition::Configure => d.on_configure(),
            Transition::Activate => d.on_activate(),
            Transition::Deactivate => d.on_deactivate(),
            Transition::Cleanup => d.on_cleanup(),
            Transition::Shutdown => d.on_shutdown(),
            Transition::Error => d.on_error(),
        };
        match outcome {
            Ok(()) => {
                self.state = to;
                if to != State::Unconfigured && to != State::Finalized {
                    self.last = self.drive.read();
                }
                Ok(to)
            }
            Err(reason) => {
                if transition == Transition::Error {
                    self.state = State::Finalized;
                }
                Err(DriveError::Failed { transition, reason })
            }
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn drive(&self) -> &D {
        &self.drive
    }

    pub fn drive_mut(&mut self) -> &mut D {
        &mut self.drive
    }

    pub fn step_index(&self) -> u64 {
        self.k
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// The e-stop is latched (pressed, and no reset since it was released).
    pub fn estopped(&self) -> bool {
        self.estop_latched
    }

    /// The fault that stopped the drive, until a reset.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// Latches the e-stop when `pressed` (the node's own input) or the drive's input is; true
    /// when this call latched it.
    pub fn check_estop(&mut self, pressed: bool) -> bool {
        let newly = !self.estop_latched && (pressed || self.drive.estop());
        self.estop_latched |= newly;
        newly
    }

    /// One period: `command`'s currents when the drive is active and nothing stops it, zero
    /// torque otherwise (None: the watchdog's or the node's own brake, `brake_reason`).
    /// Then the drive's fault, if it reports one, runs the error transition.
    pub fn step(&mut self, command: Option<&Command>, brake_reason: BrakeReason) -> Stepped {
        let stepped = match command {
            _ if self.estop_latched => Stepped::Braked(BrakeReason::EStop),
            _ if self.fault.is_some() || self.state != State::Active => {
                Stepped::Braked(BrakeReason::DriveFault)
            }
            Some(_) => Stepped::Followed,
            None => Stepped::Braked(brake_reason),
        };
        match (stepped, command) {
            (Stepped::Followed, Some(c)) => self.drive.write(c.current_a),
            _ => self.drive.brake(),
        }
        self.after_period();
        stepped
    }

    /// One period at zero current on the controller's behalf (it stopped while moving).
    pub fn coast(&mut self) {
        if self.estop_latched || self.fault.is_some() || self.state != State::Active {
            self.drive.brake();
        } else {
            self.drive.coast();
        }
        self.after_period();
    }

    fn after_period(&mut self) {
        self.k += 1;
        if self.state != State::Unconfigured && self.state != State::Finalized {
            self.last = self.drive.read();
        }
        if self.fault.is_none() {
            if let Some(reason) = self.drive.fault() {
                self.fault = Some(reason);
                // Back to unconfigured (or finalized): a reset must bring it up again.
                let _ = self.transition(Transition::Error);
            }
        }
    }

    /// True while a joint moves.
    pub fn is_moving(&self) -> bool {
        !self.drive.at_rest()
    }

    /// The sample of now, stamped `stamp_ns` (lockstep: None, the simulated time k · period).
    pub fn sensors(&self, stamp_ns: Option<u64>) -> Sensors {
        let r = self.last;
        let offsets = self.drive.homing_offset_counts();
        let mut flags = r.flags;
        if self.estop_latched {
            flags |= sensor_flags::ESTOP;
        }
        if self.fault.is_some() {
            flags |= sensor_flags::DRIVE_FAULT;
        }
        Sensors {
            header: self.header(stamp_ns),
            encoder_counts: [
                r.raw_encoder_counts[0].wrapping_add(offsets[0]),
                r.raw_encoder_counts[1].wrapping_add(offsets[1]),
            ],
            psd_counts: r.psd_counts,
            applied_current_a: r.applied_current_a,
            flags,
        }
    }

    /// The truth of now, when the drive knows it.
    pub fn truth(&self, stamp_ns: Option<u64>) -> Option<Truth> {
        let header = self.header(stamp_ns);
        self.drive.truth().map(|t| Truth { header, ..t })
    }

    fn header(&self, stamp_ns: Option<u64>) -> Header {
        let stamp = stamp_ns.unwrap_or((self.k as f64 * self.period_s * 1e9).round() as u64);
        Header::new(self.k, stamp).in_epoch(self.epoch)
    }

    /// A new run `epoch` at step 0: the drive restarted at `position_m` with `seed`, brought up
    /// again after a fault, the e-stop latch cleared. Refused while the e-stop is pressed, or
    /// when the drive cannot restart or come up: the refusal names the request's field
    /// (`position_m`) or what stands in the way (`estop`, `drive`), and says why.
    pub fn reset(
        &mut self,
        epoch: u32,
        position_m: Option<[f64; 2]>,
        seed: u64,
        estop_pressed: bool,
    ) -> Result<(), (&'static str, String)> {
        if estop_pressed || self.drive.estop() {
            return Err(("estop", "the e-stop is pressed: release it first".into()));
        }
        if self.state == State::Finalized {
            return Err(("drive", "shut down".into()));
        }
        self.drive
            .restart(position_m, seed)
            .map_err(|e| ("position_m", e))?;
        for transition in [Transition::Configure, Transition::Activate] {
            if transition.target(self.state).is_some() {
                self.transition(transition)
                    .map_err(|e| ("drive", e.to_string()))?;
            }
        }
        self.fault = None;
        self.estop_latched = false;
        self.k = 0;
        self.epoch = epoch;
        self.last = self.drive.read();
        Ok(())
    }

    /// Deactivates (power off) and shuts the drive down, as far as its state allows.
    pub fn shut_down(&mut self) -> Result<(), DriveError> {
        if self.state == State::Active {
            self.transition(Transition::Deactivate)?;
        }
        if self.state != State::Finalized {
            self.transition(Transition::Shutdown)?;
        }
        Ok(())
    }
}

/// The simulator behind the drive interface: [`Plant`], restartable from the configuration.
#[derive(Debug, Clone)]
pub struct SimDrive {
    config: Config,
    plant: Plant,
}

impl SimDrive {
    /// The configured truth at rest at `position_m`.
    pub fn new(config: &Config, position_m: [f64; 2], seed: u64) -> Result<SimDrive, String> {
        let plant = Plant::from_config(config, position_m, seed).map_err(|e| e.to_string())?;
        Ok(SimDrive {
            config: *config,
            plant,
        })
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl Drive for SimDrive {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn steps_on_demand(&self) -> bool {
        true
    }

    fn read(&self) -> Reading {
        let s = self.plant.sensors();
        Reading {
            raw_encoder_counts: s.encoder_counts,
            psd_counts: s.psd_counts,
            applied_current_a: s.applied_current_a,
            flags: s.flags,
        }
    }

    fn write(&mut self, current_a: [f64; 2]) {
        self.plant.apply(current_a);
    }

    fn brake(&mut self) {
        self.plant.brake();
    }

    fn coast(&mut self) {
        self.plant.coast();
    }

    fn at_rest(&self) -> bool {
        !self.plant.is_moving()
    }

    fn truth(&self) -> Option<Truth> {
        Some(self.plant.truth())
    }

    fn counters(&self) -> PlantStats {
        self.plant.stats()
    }

    fn restart(&mut self, position_m: Option<[f64; 2]>, seed: u64) -> Result<(), String> {
        let at = position_m.unwrap_or_else(|| self.plant.truth().position_m);
        self.plant = Plant::from_config(&self.config, at, seed).map_err(|e| e.to_string())?;
        Ok(())
    }
}

/// A drive whose states are its commands (ros2_control's mock components): the applied current
/// is the last one written, the counts are what a test sets. Faults, the e-stop input, invalid
/// readings and failing hooks are set by the test; it records the transitions it went through.
#[derive(Debug, Clone, Default)]
pub struct MockDrive {
    pub reading: Reading,
    pub homing_offset_counts: [i64; 2],
    pub moving: bool,
    pub fault: Option<String>,
    pub estop: bool,
    /// The hook of this transition fails with this reason.
    pub failing: Option<(Transition, String)>,
    /// The hooks run, in order.
    pub transitions: Vec<Transition>,
    pub counters: PlantStats,
}

impl MockDrive {
    fn hook(&mut self, transition: Transition) -> Result<(), String> {
        self.transitions.push(transition);
        match &self.failing {
            Some((t, reason)) if *t == transition => Err(reason.clone()),
            _ => Ok(()),
        }
    }

    fn period(&mut self, current_a: [f64; 2], flags: u32) {
        self.counters.steps += 1;
        self.reading.applied_current_a = current_a;
        self.reading.flags = (self.reading.flags
            & (sensor_flags::PSD_INVALID | sensor_flags::ENCODER_INVALID))
            | flags;
    }
}

impl Drive for MockDrive {
    fn name(&self) -> &'static str {
        "mock"
    }
    fn steps_on_demand(&self) -> bool {
        true
    }
    fn on_configure(&mut self) -> Result<(), String> {
        self.hook(Transition::Configure)
    }
    fn on_activate(&mut self) -> Result<(), String> {
        self.hook(Transition::Activate)
    }
    fn on_deactivate(&mut self) -> Result<(), String> {
        self.hook(Transition::Deactivate)
    }
    fn on_cleanup(&mut self) -> Result<(), String> {
        self.hook(Transition::Cleanup)
    }
    fn on_shutdown(&mut self) -> Result<(), String> {
        self.hook(Transition::Shutdown)
    }
    fn on_error(&mut self) -> Result<(), String> {
        self.hook(Transition::Error)
    }
    fn read(&self) -> Reading {
        self.reading
    }
    fn write(&mut self, current_a: [f64; 2]) {
        self.period(current_a, 0);
    }
    fn brake(&mut self) {
        self.counters.braked_steps += 1;
        self.period([0.0; 2], sensor_flags::WATCHDOG_BRAKE);
    }
    fn coast(&mut self) {
        self.period([0.0; 2], 0);
    }
    fn at_rest(&self) -> bool {
        !self.moving
    }
    fn fault(&self) -> Option<String> {
        self.fault.clone()
    }
    fn estop(&self) -> bool {
        self.estop
    }
    fn homing_offset_counts(&self) -> [i64; 2] {
        self.homing_offset_counts
    }
    fn counters(&self) -> PlantStats {
        self.counters
    }
    fn restart(&mut self, position_m: Option<[f64; 2]>, _seed: u64) -> Result<(), String> {
        match position_m {
            None => Ok(()),
            Some(_) => Err("the mock drive does not move".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(current_a: [f64; 2]) -> Command {
        Command {
            header: Header::new(0, 0),
            current_a,
            estimate_seq: None,
        }
    }

    fn mock() -> Hardware<MockDrive> {
        Hardware::bring_up(MockDrive::default(), 1e-3, 7).unwrap()
    }

    #[test]
    fn bring_up_configures_then_activates_and_shut_down_reverses_it() {
        let mut hw = mock();
        assert_eq!(hw.state(), State::Active);
        hw.shut_down().unwrap();
        assert_eq!(hw.state(), State::Finalized);
        use Transition::*;
        assert_eq!(
            hw.drive().transitions,
            [Configure, Activate, Deactivate, Shutdown]
        );
    }

    #[test]
    fn a_transition_out_of_order_is_refused_and_the_drive_never_sees_it() {
        let mut hw = mock();
        let refused = hw.transition(Transition::Configure).unwrap_err();
        assert_eq!(
            refused.to_string(),
            "configure: not allowed from Active",
            "{refused}"
        );
        hw.transition(Transition::Deactivate).unwrap();
        assert!(hw.transition(Transition::Deactivate).is_err());
        assert_eq!(
            hw.drive().transitions.len(),
            3,
            "{:?}",
            hw.drive().transitions
        );
        assert_eq!(hw.state(), State::Inactive);
    }

    #[test]
    fn a_failing_hook_leaves_the_state_and_names_the_transition_and_reason() {
        let drive = MockDrive {
            failing: Some((Transition::Activate, "amplifier not powered".into())),
            ..MockDrive::default()
        };
        let refused = Hardware::bring_up(drive, 1e-3, 1).unwrap_err();
        assert_eq!(refused.to_string(), "activate: amplifier not powered");
        let mut hw = mock();
        hw.drive_mut().failing = Some((Transition::Deactivate, "brake not engaged".into()));
        let refused = hw.transition(Transition::Deactivate).unwrap_err();
        assert_eq!(refused.to_string(), "deactivate: brake not engaged");
        assert_eq!(hw.state(), State::Active);
    }

    #[test]
    fn an_active_drive_follows_commands_and_an_inactive_one_brakes() {
        let mut hw = mock();
        assert_eq!(
            hw.step(Some(&command([0.5, -0.25])), BrakeReason::Watchdog),
            Stepped::Followed
        );
        let s = hw.sensors(None);
        assert_eq!(s.applied_current_a, [0.5, -0.25]);
        assert_eq!(
            (s.header.seq, s.header.epoch, s.header.stamp_ns),
            (1, 7, 1_000_000)
        );
        hw.transition(Transition::Deactivate).unwrap();
        assert_eq!(
            hw.step(Some(&command([0.5, -0.25])), BrakeReason::Watchdog),
            Stepped::Braked(BrakeReason::DriveFault)
        );
        assert_eq!(hw.sensors(None).applied_current_a, [0.0; 2]);
        assert_eq!(
            hw.step(None, BrakeReason::Watchdog),
            Stepped::Braked(BrakeReason::DriveFault)
        );
        assert_eq!(hw.drive().counters.braked_steps, 2);
    }

    #[test]
    fn the_estop_latches_and_brakes_whatever_the_commands_say_until_released_and_reset() {
        let mut hw = mock();
        assert!(hw.check_estop(true), "the press latches");
        assert!(!hw.check_estop(true), "once");
        for _ in 0..3 {
            assert!(!hw.check_estop(false), "released, still latched");
            assert_eq!(
                hw.step(Some(&command([1.0, 1.0])), BrakeReason::Watchdog),
                Stepped::Braked(BrakeReason::EStop)
            );
            let s = hw.sensors(None);
            assert_ne!(s.flags & sensor_flags::ESTOP, 0);
            assert_eq!(s.applied_current_a, [0.0; 2]);
        }
        // The drive's own input counts as well, and a reset is refused while either is pressed.
        hw.drive_mut().estop = true;
        assert_eq!(hw.reset(8, None, 1, false).unwrap_err().0, "estop");
        hw.drive_mut().estop = false;
        assert_eq!(hw.reset(8, None, 1, true).unwrap_err().0, "estop");
        hw.reset(8, None, 1, false).unwrap();
        assert!(!hw.estopped());
        let s = hw.sensors(None);
        assert_eq!(
            (s.flags & sensor_flags::ESTOP, s.header.seq, s.header.epoch),
            (0, 0, 8)
        );
        assert_eq!(
            hw.step(Some(&command([1.0, 1.0])), BrakeReason::Watchdog),
            Stepped::Followed
        );
    }

    #[test]
    fn a_fault_runs_the_error_transition_and_a_reset_brings_the_drive_up_again() {
        let mut hw = mock();
        hw.drive_mut().fault = Some("following error".into());
        hw.step(Some(&command([1.0, 0.0])), BrakeReason::Watchdog);
        assert_eq!(hw.fault(), Some("following error"));
        assert_eq!(hw.state(), State::Unconfigured);
        assert_ne!(hw.sensors(None).flags & sensor_flags::DRIVE_FAULT, 0);
        assert_eq!(
            hw.step(Some(&command([1.0, 0.0])), BrakeReason::Watchdog),
            Stepped::Braked(BrakeReason::DriveFault)
        );
        hw.drive_mut().fault = None;
        hw.reset(2, None, 1, false).unwrap();
        assert_eq!((hw.state(), hw.fault()), (State::Active, None));
        use Transition::*;
        assert_eq!(
            hw.drive().transitions,
            [Configure, Activate, Error, Configure, Activate]
        );
        // A drive that cannot recover is finalized, and no reset brings it back.
        let mut hw = Hardware::bring_up(
            MockDrive {
                failing: Some((Error, "link lost".into())),
                fault: Some("link lost".into()),
                ..MockDrive::default()
            },
            1e-3,
            1,
        )
        .unwrap();
        hw.step(None, BrakeReason::Watchdog);
        assert_eq!(hw.state(), State::Finalized);
        assert_eq!(hw.reset(2, None, 1, false).unwrap_err().0, "drive");
    }

    #[test]
    fn homing_offsets_and_invalid_readings_reach_the_sample() {
        let mut hw = mock();
        let d = hw.drive_mut();
        d.reading.raw_encoder_counts = [100, -100];
        d.reading.flags = sensor_flags::PSD_INVALID;
        d.homing_offset_counts = [-40, 2];
        hw.step(Some(&command([0.1, 0.1])), BrakeReason::Watchdog);
        let s = hw.sensors(None);
        assert_eq!(s.encoder_counts, [60, -98]);
        assert_eq!(s.flags, sensor_flags::PSD_INVALID);
    }

    #[test]
    fn hardware_refuses_to_be_moved_by_a_reset() {
        let mut hw = mock();
        let (field, reason) = hw.reset(2, Some([0.01, 0.06]), 1, false).unwrap_err();
        assert_eq!(field, "position_m", "{reason}");
    }

    /// The simulator behind the interface publishes what the plant itself reads, to the bit,
    /// through commands, saturation, brakes, coasts and a reset.
    #[test]
    fn the_sim_drive_gives_the_plants_own_samples_to_the_bit() {
        let config = Config::default_config().unwrap();
        let start = config.trajectory.center_m;
        let mut plant = Plant::from_config(&config, start, 3).unwrap();
        plant.set_epoch(5);
        let drive = SimDrive::new(&config, start, 3).unwrap();
        let mut hw = Hardware::bring_up(drive, config.control.period_s(), 5).unwrap();
        let same = |plant: &Plant, hw: &Hardware<SimDrive>| {
            assert_eq!(plant.sensors(), hw.sensors(None));
            assert_eq!(Some(plant.truth()), hw.truth(None));
        };
        same(&plant, &hw);
        for k in 0..3000u32 {
            let current = [0.3 * f64::from(k % 7) - 0.9, 40.0 * f64::from(k % 2) - 20.0];
            match k % 50 {
                10 => {
                    plant.brake();
                    hw.step(None, BrakeReason::Watchdog);
                }
                20 => {
                    plant.coast();
                    hw.coast();
                }
                _ => {
                    plant.step(&command(current));
                    hw.step(Some(&command(current)), BrakeReason::Watchdog);
                }
            }
            same(&plant, &hw);
        }
        assert_eq!(plant.stats(), hw.drive().counters());
        let mut plant = Plant::from_config(&config, [0.016, 0.064], 9).unwrap();
        plant.set_epoch(6);
        hw.reset(6, Some([0.016, 0.064]), 9, false).unwrap();
        same(&plant, &hw);
    }
}
