//! The pantograph controller: reference trajectories, the IK integrator, and the paper's control
//! laws in joint-space and task-space measurement (docs/control.md §6–7).
//!
//! # Layout
//! - [`trajectory`]: circles, holds and timed paths, and their validation before motion;
//! - [`feed`]: a timed path followed, its check, and the feed (pause, resume, override);
//! - [`upload`]: a timed path received in parts over the network;
//! - [`ik`]: the feedback-stabilised IK integrator (eq. 14–17);
//! - this file: [`Controller`], a sans-I/O step type:
//!   `Controller::step(&Sensors, Option<&Estimate>) -> Command`.
//!
//! # Laws
//! With e = q_d − q_m and q̈ref = q̈d + Kp·e + Kv·ė (q_m from the encoders in joint
//! measurement, the equivalent joint position q_x from the PSD in task measurement):
//! - DOB off: independent joint PD, τ_i = Mn_ii·q̈ref_i;
//! - joint measurement, DOB on (eq. 26): τ = b_n + g_n + d̂ + Mn·q̈ref;
//! - task measurement, DOB on (eq. 33): F = bt_n + gt_n + F̂ + Mt_n·ẍref with
//!   ẍref = ẍd + Kp·(x_d − x) + Kv·(ẋd − ẋ), and τ = Jᵀ F.
//!
//! Only nominal parameters are used. The DOB compensation is weighted by a factor that ramps
//! between 0 and 1 over `dob_fade_s` as estimates are fresh or stale, so it never jumps.

#[cfg(feature = "node")]
pub mod cli;
pub mod feed;
pub mod ik;
pub mod inbox;
#[cfg(feature = "node")]
pub mod node;
pub mod requests;
pub mod stability;
#[cfg(feature = "node")]
pub mod start;
pub mod trajectory;
pub mod upload;

use nalgebra::{Matrix2, Vector2};
use panto_model::dynamics::Dynamics;
use panto_model::filter::PseudoDerivative;
use panto_model::isa::Isa;
use panto_model::kinematics::{forward, CarriedPose, CarriedUnit, KinematicsError, Pose};
use panto_model::sensors::{encoder_angles, psd_position};
use panto_model::{Config, ControlParams, LimitParams, RobotParams, SensorParams};
pub use panto_protocol::Measurement;
use panto_protocol::{Command, Estimate, Header, LastValid, MotionState, Sensors};
use serde::{Deserialize, Serialize};

pub use feed::{FeedChange, FeedClock};
pub use ik::IkIntegrator;
pub use stability::StabilityError;
pub use trajectory::{Circle, Reference, Trajectory, TrajectoryError};

/// Why new gains are refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainError {
    #[error("{field}: must be finite and {}, got {value}", if *field == "kp_per_s2" { "> 0" } else { ">= 0" })]
    Invalid { field: &'static str, value: f64 },
    #[error(transparent)]
    Unstable(#[from] StabilityError),
}

/// Measurement and whether the DOB (with feedback linearisation) is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mode {
    pub measurement: Measurement,
    pub dob: bool,
}

/// The paper's four cases (docs/control.md §7), in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Case {
    JointPd,
    JointDob,
    TaskPd,
    TaskDob,
}

impl Case {
    pub const ALL: [Case; 4] = [Case::JointPd, Case::JointDob, Case::TaskPd, Case::TaskDob];

    pub fn name(self) -> &'static str {
        match self {
            Case::JointPd => "joint-pd",
            Case::JointDob => "joint-dob",
            Case::TaskPd => "task-pd",
            Case::TaskDob => "task-dob",
        }
    }

    pub fn from_name(name: &str) -> Option<Case> {
        Case::ALL.into_iter().find(|c| c.name() == name)
    }

    pub fn mode(self) -> Mode {
        let (measurement, dob) = match self {
            Case::JointPd => (Measurement::Joint, false),
            Case::JointDob => (Measurement::Joint, true),
            Case::TaskPd => (Measurement::Task, false),
            Case::TaskDob => (Measurement::Task, true),
        };
        Mode { measurement, dob }
    }

    pub fn description(self) -> &'static str {
        match self {
            Case::JointPd => "joint-space measurement, independent joint PD (Fig. 8)",
            Case::JointDob => "joint-space measurement, feedback linearisation + DOB (eq. 26)",
            Case::TaskPd => "task-space measurement, independent joint PD (Fig. 9)",
            Case::TaskDob => "task-space measurement, feedback linearisation + task DOB (eq. 33)",
        }
    }
}

/// Counters the controller keeps about itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControllerStats {
    pub steps: u64,
    /// Steps whose command was clipped to the current limit.
    pub saturated: u64,
    /// Steps that could not be computed (unmappable reading): zero current was sent.
    pub faults: u64,
    /// Steps with a fresh, valid estimate.
    pub estimates_fresh: u64,
    /// Steps in DOB mode without one.
    pub estimates_stale: u64,
    /// Samples that marked a reading invalid (the last valid one was used).
    pub invalid_readings: u64,
}

/// The active trajectory and the step it started at.
#[derive(Debug, Clone)]
struct Active {
    trajectory: Trajectory,
    start_seq: Option<u64>,
    reference_ik: Option<IkIntegrator>,
    /// The reference's e(φ), carried from step to step.
    phase: CarriedUnit,
    /// A path's own time once its feed was changed (None: the path's time is the trajectory's).
    feed: Option<FeedClock>,
}

/// One controller for one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    nominal: RobotParams,
    /// The nominal model, constants computed once.
    dynamics: Dynamics,
    sensor: SensorParams,
    control: ControlParams,
    /// What a path may ask (`[limits]`): a path or circle asking more is refused.
    limits: LimitParams,
    mode: Mode,
    active: Option<Active>,
    measured_ik: Option<IkIntegrator>,
    /// The loop closed at the encoder angles (joint measurement), from the last step's.
    encoder_pose: CarriedPose,
    encoder_velocity: PseudoDerivative,
    psd_joint_velocity: PseudoDerivative,
    psd_velocity: PseudoDerivative,
    dob_weight: f64,
    joint_disturbance: Vector2<f64>,
    task_disturbance: Vector2<f64>,
    stats: ControllerStats,
    /// The last valid reading of each sensor (an invalid one is never measured with).
    last_valid: LastValid,
    /// What the laws run compiled for.
    isa: Isa,
}

/// Everything the laws need at one step.
struct Measured {
    q: Vector2<f64>,
    /// The loop closed at `q`, when the IK integrator already holds it.
    pose: Option<Pose>,
    qd: Vector2<f64>,
    x: Vector2<f64>,
    xd: Vector2<f64>,
}

impl Controller {
    /// A controller in `mode`; a DOB mode is refused when the loop fails the stability check
    /// at the configured rate, gains and estimate delay (docs/control.md §5).
    pub fn new(
        nominal: RobotParams,
        sensor: SensorParams,
        control: ControlParams,
        mode: Mode,
    ) -> Result<Self, StabilityError> {
        if mode.dob {
            stability::check(&control)?;
        }
        let ts = control.period_s();
        let velocity = || PseudoDerivative::new(control.velocity_filter_rad_s, ts);
        Ok(Controller {
            nominal,
            dynamics: Dynamics::new(&nominal),
            sensor,
            control,
            limits: LimitParams::default(),
            mode,
            active: None,
            measured_ik: None,
            encoder_pose: CarriedPose::default(),
            encoder_velocity: velocity(),
            psd_joint_velocity: velocity(),
            psd_velocity: velocity(),
            dob_weight: 0.0,
            joint_disturbance: Vector2::zeros(),
            task_disturbance: Vector2::zeros(),
            stats: ControllerStats::default(),
            last_valid: LastValid::default(),
            isa: Isa::detect(),
        })
    }

    pub fn from_config(config: &Config, mode: Mode) -> Result<Self, StabilityError> {
        let mut controller = Controller::new(config.robot, config.sensors, config.control, mode)?;
        controller.limits = config.limits;
        Ok(controller)
    }

    /// What a trajectory may ask from now on.
    pub fn set_limits(&mut self, limits: LimitParams) {
        self.limits = limits;
    }

    pub fn limits(&self) -> &LimitParams {
        &self.limits
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Switches measurement or DOB; turning the DOB on is refused if the loop would be unstable.
    pub fn set_mode(&mut self, mode: Mode) -> Result<(), StabilityError> {
        if mode.dob {
            stability::check(&self.control)?;
        }
        self.mode = mode;
        Ok(())
    }

    /// Changes Kp and Kv; refused (nothing changes) when non-finite, negative, or when the DOB
    /// is on and the loop would fail the stability check.
    pub fn set_gains(&mut self, kp_per_s2: f64, kv_per_s: f64) -> Result<(), GainError> {
        if !(kp_per_s2.is_finite() && kp_per_s2 > 0.0) {
            return Err(GainError::Invalid {
                field: "kp_per_s2",
                value: kp_per_s2,
            });
        }
        if !(kv_per_s.is_finite() && kv_per_s >= 0.0) {
            return Err(GainError::Invalid {
                field: "kv_per_s",
                value: kv_per_s,
            });
        }
        let control = ControlParams {
            kp_per_s2,
            kv_per_s,
            ..self.control
        };
        if self.mode.dob {
            stability::check(&control)?;
        }
        self.control = control;
        Ok(())
    }

    /// Runs the laws compiled for `isa` from now on (the detected one by default).
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = isa;
    }

    pub fn stats(&self) -> ControllerStats {
        ControllerStats {
            invalid_readings: self.last_valid.invalid,
            ..self.stats
        }
    }

    /// Current weight of the DOB compensation, in [0, 1].
    pub fn dob_weight(&self) -> f64 {
        self.dob_weight
    }

    /// Validates and starts `trajectory` at the next step; a refused trajectory changes nothing.
    pub fn set_trajectory(&mut self, trajectory: Trajectory) -> Result<(), TrajectoryError> {
        trajectory.validate(&self.nominal, &self.control, &self.limits)?;
        self.start_checked(trajectory);
        Ok(())
    }

    /// Starts `trajectory` at the next step without checking it again: a path
    /// [`upload::check`] accepted for this controller's robot and limits.
    pub(crate) fn start_checked(&mut self, trajectory: Trajectory) {
        self.active = Some(Active {
            trajectory,
            start_seq: None,
            reference_ik: None,
            phase: CarriedUnit::default(),
            feed: None,
        });
    }

    /// Stops: zero current from the next step on.
    pub fn stop(&mut self) {
        self.active = None;
    }

    /// Seconds since the active trajectory started, if one is running.
    pub fn trajectory_time(&self, seq: u64) -> Option<f64> {
        let start = self.active.as_ref()?.start_seq?;
        Some(seq.saturating_sub(start) as f64 * self.control.period_s())
    }

    /// The active trajectory, if any.
    pub fn trajectory(&self) -> Option<Trajectory> {
        self.active.as_ref().map(|a| a.trajectory.clone())
    }

    /// Step index at which the active trajectory started (None before its first step).
    pub fn start_seq(&self) -> Option<u64> {
        self.active.as_ref()?.start_seq
    }

    /// What the controller is doing at step `seq`.
    pub fn motion_state(&self, seq: u64) -> MotionState {
        match &self.active {
            None => MotionState::Stopped,
            Some(Active {
                trajectory: Trajectory::Hold { .. },
                ..
            }) => MotionState::Holding,
            Some(Active {
                trajectory,
                start_seq,
                feed,
                ..
            }) => {
                let steps = (trajectory.duration_s() * self.control.rate_hz).round() as u64;
                match (*start_seq, feed) {
                    // The path's own time reached its end a step ago.
                    (Some(start), Some(clock)) => {
                        let ts = self.control.period_s();
                        let t = seq.saturating_sub(start) as f64 * ts;
                        match clock.at(t - ts).0 >= trajectory.duration_s() - 1e-9 {
                            true => MotionState::Done,
                            false => MotionState::Moving,
                        }
                    }
                    // Same count as the in-process experiment: steps 0..=round(duration/Ts).
                    (Some(start), None) if seq.saturating_sub(start) > steps => MotionState::Done,
                    _ => MotionState::Moving,
                }
            }
        }
    }

    pub fn control(&self) -> &ControlParams {
        &self.control
    }

    /// Command(k) from Sensors(k) and the newest estimate available.
    pub fn step(&mut self, sensors: &Sensors, estimate: Option<&Estimate>) -> Command {
        self.stats.steps += 1;
        let seq = sensors.header.seq;
        let isa = self.isa;
        let current = isa.run(|| {
            self.update_disturbance(seq, estimate);
            self.current(seq, sensors)
        });
        Command {
            header: Header::new(seq, sensors.header.stamp_ns).in_epoch(sensors.header.epoch),
            current_a: current.into(),
            estimate_seq: estimate.map(|e| e.header.seq),
        }
    }

    /// Ramps the compensation weight and keeps the newest fresh estimate.
    #[inline(always)]
    fn update_disturbance(&mut self, seq: u64, estimate: Option<&Estimate>) {
        let max_age = (self.control.max_estimate_age_s * self.control.rate_hz).round() as u64;
        let fresh =
            estimate.filter(|e| e.valid && e.header.seq <= seq && seq - e.header.seq <= max_age);
        let step = self.control.period_s() / self.control.dob_fade_s;
        match fresh {
            Some(e) if self.mode.dob => {
                let joint = Vector2::from(e.joint_disturbance_nm);
                let task = Vector2::from(e.task_disturbance_n);
                if joint.iter().chain(task.iter()).all(|v| v.is_finite()) {
                    self.joint_disturbance = joint;
                    self.task_disturbance = task;
                    self.stats.estimates_fresh += 1;
                    self.dob_weight = (self.dob_weight + step).min(1.0);
                    return;
                }
                self.stats.estimates_stale += 1;
            }
            _ if self.mode.dob => self.stats.estimates_stale += 1,
            _ => {}
        }
        self.dob_weight = (self.dob_weight - step).max(0.0);
    }

    /// The current for this step, zero on a fault or when stopped. Always inlined, as what it
    /// calls here, into [`Isa::run`]'s copy.
    #[inline(always)]
    fn current(&mut self, seq: u64, sensors: &Sensors) -> Vector2<f64> {
        match self.measure(sensors) {
            Ok(measured) => match self.effort(seq, &measured) {
                Ok(Some(torque)) => self.current_for(torque),
                Ok(None) => Vector2::zeros(),
                Err(_) => {
                    self.stats.faults += 1;
                    Vector2::zeros()
                }
            },
            Err(_) => {
                self.stats.faults += 1;
                Vector2::zeros()
            }
        }
    }

    #[inline(always)]
    fn measure(&mut self, sensors: &Sensors) -> Result<Measured, KinematicsError> {
        let (encoder_counts, psd_counts) = self.last_valid.counts(sensors);
        let q_enc = encoder_angles(&self.sensor, self.nominal.gear_ratio, encoder_counts);
        let qd_enc = self.encoder_velocity.update(q_enc);
        let x = psd_position(&self.sensor, psd_counts);
        let xd = self.psd_velocity.update(x);
        let q_x = match self.measured_ik.as_mut() {
            Some(ik) => ik.update(x),
            None => {
                IkIntegrator::new(self.nominal.links, self.control.ik_gain_per_step, x).map(|ik| {
                    self.measured_ik = Some(ik);
                    ik.joints()
                })
            }
        };
        let q_x = match q_x {
            Ok(q) => q,
            Err(e) => {
                // A reading the nominal model cannot map: restart the integrator on the next one.
                self.measured_ik = None;
                self.psd_joint_velocity.reset();
                if self.mode.measurement == Measurement::Task {
                    return Err(e);
                }
                q_enc
            }
        };
        let qd_x = self.psd_joint_velocity.update(q_x);
        Ok(match self.mode.measurement {
            Measurement::Joint => Measured {
                q: q_enc,
                pose: None,
                qd: qd_enc,
                x,
                xd,
            },
            Measurement::Task => Measured {
                q: q_x,
                // In task mode q_x always comes from the integrator (an error returned above).
                pose: self.measured_ik.as_mut().and_then(|ik| ik.pose().ok()),
                qd: qd_x,
                x,
                xd,
            },
        })
    }

    /// Joint torque for this step, or None when stopped.
    #[inline(always)]
    fn effort(&mut self, seq: u64, m: &Measured) -> Result<Option<Vector2<f64>>, KinematicsError> {
        let Some(active) = self.active.as_mut() else {
            return Ok(None);
        };
        let start = *active.start_seq.get_or_insert(seq);
        let t = seq.saturating_sub(start) as f64 * self.control.period_s();
        let r = match (&active.feed, &active.trajectory) {
            (Some(clock), Trajectory::Path(path)) => clock.reference(path, t),
            _ => active.trajectory.sample_carried(t, &mut active.phase),
        };
        let links = self.nominal.links;
        let (kp, kv) = (self.control.kp_per_s2, self.control.kv_per_s);
        let pose = match m.pose {
            Some(pose) => pose,
            None => self.encoder_pose.at(&links, m.q)?,
        };
        let w = self.dob_weight;
        if self.mode.measurement == Measurement::Task && self.mode.dob {
            // Task-space law on the PSD reading, against the task-space reference itself: no
            // joint reference (its integrator starts afresh if a joint law takes over). J at
            // the equivalent joint position q_x.
            active.reference_ik = None;
            let j_inv = pose.jacobian_inverse(&links)?;
            let terms = self.dynamics.evaluate_at(&pose, j_inv * m.xd);
            let task = terms.task_space_with(j_inv);
            let xdd_ref =
                r.acceleration_m_s2 + kp * (r.position_m - m.x) + kv * (r.velocity_m_s - m.xd);
            let force = task.bias + task.gravity + w * self.task_disturbance + task.mass * xdd_ref;
            return Ok(Some(terms.jacobian.transpose() * force));
        }

        // The joint laws: reference joint angles, rates and accelerations through the nominal
        // kinematics at q_d.
        let q_d = match active.reference_ik.as_mut() {
            Some(ik) => ik.update(r.position_m)?,
            None => {
                let ik = IkIntegrator::new(links, self.control.ik_gain_per_step, r.position_m)?;
                active.reference_ik = Some(ik);
                ik.joints()
            }
        };
        let pose_d = match active.reference_ik.as_mut() {
            Some(ik) => ik.pose()?,
            None => forward(&links, q_d)?,
        };
        let j_inv_d = pose_d.jacobian_inverse(&links)?;
        let qd_d = j_inv_d * r.velocity_m_s;
        let jdot_qdot_d = pose_d
            .rates(&links, &pose_d.jacobian(&links), qd_d)
            .position_ddot_vp;
        let qdd_d = j_inv_d * (r.acceleration_m_s2 - jdot_qdot_d);
        let qdd_ref = qdd_d + kp * (q_d - m.q) + kv * (qd_d - m.qd);
        let terms = self.dynamics.evaluate_at(&pose, m.qd);
        Ok(Some(if self.mode.dob {
            // Joint measurement: feedback linearisation and the joint DOB.
            terms.bias + terms.gravity + w * self.joint_disturbance + terms.mass * qdd_ref
        } else {
            // Independent joint PD on the nominal inertias.
            diagonal(&terms.mass).component_mul(&qdd_ref)
        }))
    }

    #[inline(always)]
    fn current_for(&mut self, torque: Vector2<f64>) -> Vector2<f64> {
        let per_amp = self.nominal.gear_ratio * self.nominal.torque_constant_nm_per_a;
        let limit = self.nominal.current_limit_a;
        let current = torque / per_amp;
        if !current.iter().all(|i| i.is_finite()) {
            self.stats.faults += 1;
            return Vector2::zeros();
        }
        let clipped = current.map(|i| i.clamp(-limit, limit));
        if clipped != current {
            self.stats.saturated += 1;
        }
        clipped
    }
}

/// Diagonal of a matrix as a vector (the independent-joint inertias).
pub fn diagonal(m: &Matrix2<f64>) -> Vector2<f64> {
    Vector2::new(m[(0, 0)], m[(1, 1)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_names_round_trip_in_paper_order() {
        let names: Vec<_> = Case::ALL.iter().map(|c| c.name()).collect();
        assert_eq!(names, ["joint-pd", "joint-dob", "task-pd", "task-dob"]);
        #[derive(serde::Serialize, serde::Deserialize)]
        struct Named {
            case: Case,
        }
        for c in Case::ALL {
            assert_eq!(Case::from_name(c.name()), Some(c));
            // A manifest writes a case by the same name.
            let text = toml::to_string(&Named { case: c }).unwrap();
            assert_eq!(text.trim(), format!("case = \"{}\"", c.name()));
            assert_eq!(toml::from_str::<Named>(&text).unwrap().case, c);
        }
        assert_eq!(Case::from_name("nope"), None);
    }

    #[test]
    fn stopped_controller_sends_zero_and_refused_trajectory_changes_nothing() {
        let cfg = Config::default_config().unwrap();
        let mut ctl = Controller::from_config(&cfg, Case::TaskDob.mode()).unwrap();
        let s = Sensors {
            header: Header::new(3, 300_000),
            encoder_counts: [628, 395],
            psd_counts: [15_000, 65_000],
            applied_current_a: [0.0; 2],
            flags: 0,
        };
        assert_eq!(ctl.step(&s, None).current_a, [0.0, 0.0]);
        let bad = Trajectory::Circle(Circle {
            center_m: [0.015, 0.2],
            radius_m: 50e-6,
            period_s: 2.0,
            turns: 1.0,
            ramp_s: 0.5,
        });
        assert!(ctl.set_trajectory(bad).is_err());
        assert_eq!(ctl.step(&s, None).current_a, [0.0, 0.0]);
        assert_eq!(ctl.step(&s, None).header.seq, 3);
    }

    #[test]
    fn dob_weight_fades_without_jumps() {
        let cfg = Config::default_config().unwrap();
        let mut ctl = Controller::from_config(&cfg, Case::TaskDob.mode()).unwrap();
        let est = |seq| Estimate {
            header: Header::new(seq, 0),
            valid: true,
            joint_disturbance_nm: [1e-4, 0.0],
            task_disturbance_n: [1e-3, 0.0],
        };
        let step = cfg.control.period_s() / cfg.control.dob_fade_s;
        let mut last = 0.0;
        for seq in 0..300u64 {
            // Fresh for 150 steps, then missing.
            let e = (seq < 150).then(|| est(seq));
            ctl.update_disturbance(seq, e.as_ref());
            assert!((ctl.dob_weight() - last).abs() <= step + 1e-12);
            last = ctl.dob_weight();
            if seq == 120 {
                assert_eq!(ctl.dob_weight(), 1.0);
            }
        }
        assert_eq!(ctl.dob_weight(), 0.0);
        // An estimate too old is stale.
        ctl.update_disturbance(1000, Some(&est(10)));
        assert_eq!(ctl.dob_weight(), 0.0);
    }

    #[test]
    fn unstable_dob_settings_are_refused() {
        let mut cfg = Config::paper_gains().unwrap();
        let mut ctl = Controller::from_config(&cfg, Case::TaskPd.mode()).unwrap();
        assert!(matches!(
            ctl.set_gains(f64::NAN, 200.0),
            Err(GainError::Invalid {
                field: "kp_per_s2",
                ..
            })
        ));
        ctl.set_mode(Case::TaskDob.mode()).unwrap();
        assert!(matches!(
            ctl.set_gains(4.0e6, 4000.0),
            Err(GainError::Unstable(_))
        ));
        assert_eq!(ctl.mode(), Case::TaskDob.mode());
        cfg.control.rate_hz = 1000.0;
        assert!(Controller::from_config(&cfg, Case::JointDob.mode()).is_err());
        let mut pd = Controller::from_config(&cfg, Case::JointPd.mode()).unwrap();
        assert!(pd.set_mode(Case::JointDob.mode()).is_err());
        assert_eq!(pd.mode(), Case::JointPd.mode());
    }

    /// A sample that marks its PSD reading invalid is measured with the last valid one: the
    /// loop closed on a plant whose every fifth PSD reading is garbage flagged invalid gives,
    /// bit for bit, the commands of a plant whose PSD repeats its last reading then, and the
    /// observer's estimates are the same too.
    #[test]
    fn an_invalid_psd_reading_is_never_measured_with() {
        use panto_protocol::sensor_flags::PSD_INVALID;
        let cfg = Config::default_config().unwrap();
        let run = |garbage: bool| {
            let mut plant =
                panto_plant_sim::Plant::from_config(&cfg, cfg.trajectory.center_m, 1).unwrap();
            let mut ctl = Controller::from_config(&cfg, Case::TaskDob.mode()).unwrap();
            let mut observer = panto_observer::Observer::from_config(&cfg);
            ctl.set_trajectory(Trajectory::Hold {
                position_m: [0.0151, 0.0649],
            })
            .unwrap();
            let (mut commands, mut estimates, mut last_psd) = (vec![], vec![], [0; 2]);
            for k in 0..2000u64 {
                let mut s = plant.sensors();
                if k % 5 == 3 {
                    s.flags |= PSD_INVALID;
                    s.psd_counts = if garbage { [0, 0] } else { last_psd };
                } else {
                    last_psd = s.psd_counts;
                }
                let e = observer.step(&s);
                let c = ctl.step(&s, Some(&e));
                plant.step(&c);
                commands.push(c.current_a);
                estimates.push(e.task_disturbance_n);
            }
            (commands, estimates, ctl.stats(), observer.stats())
        };
        let (flagged, flagged_estimates, ctl, obs) = run(true);
        let (repeated, repeated_estimates, _, _) = run(false);
        assert!(flagged == repeated, "the commands differ");
        assert!(
            flagged_estimates == repeated_estimates,
            "the estimates differ"
        );
        assert_eq!((ctl.invalid_readings, obs.invalid_readings), (400, 400));
        assert_eq!(ctl.faults, 0);
    }
}
