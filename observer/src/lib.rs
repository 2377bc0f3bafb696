//! Disturbance observers (docs/control.md §5; paper eq. 24–25 and 31–32).
//!
//! [`Observer::step`] takes Sensors(k) — which carry the current the amplifier really drove over
//! the previous period, after saturation — and returns Estimate(k) with both estimates:
//! - joint space: d̂ = Q(u + g·Mn·q̇) − g·Mn·q̇ on the encoder angles, u = τ − (b_n + g_n);
//! - task space: F̂, the same on the PSD reading with Mt_n = J⁻ᵀ·Mn·J⁻¹ and u = J⁻ᵀτ − (bt_n + gt_n).
//!
//! Q = g/(s + g) is discretised with backward Euler, the velocity with the Tustin
//! pseudo-derivative. Only the nominal model is used: the observer never sees the truth.
//! On a skipped sample the velocity filters restart while the estimate is held, so the
//! compensation does not jump; a non-finite result resets the observer and is never published.

#[cfg(feature = "node")]
pub mod cli;
pub mod intake;
#[cfg(feature = "node")]
pub mod node;

use nalgebra::{Matrix2, Vector2};
use panto_model::dynamics::{self, Dynamics};
use panto_model::filter::{DobLowPass, PseudoDerivative};
use panto_model::isa::Isa;
use panto_model::kinematics::{inverse_pose, CarriedPose, Pose};
use panto_model::sensors::{encoder_angles, psd_position};
use panto_model::{Config, ControlParams, Links, RobotParams, SensorParams};
use panto_protocol::{Estimate, Header, LastValid, Sensors};

/// The DOB of one space: the low-pass defined once in [`panto_model::filter`], on 2-vectors.
pub type DobFilter = DobLowPass<Vector2<f64>>;

/// How many PSD readings [`ReadingMaps`] keeps.
pub const READING_MAPS: usize = 4;

/// The nominal loop closed at each of the last [`READING_MAPS`] PSD readings, with its J⁻¹.
///
/// The PSD reports whole counts (1 µm): the noise flips a slow motion between a few neighbouring
/// readings, and the same reading maps to the same pose. On the 100 µm circle of the experiments
/// 92 % of the readings are one of the last four, 76 % on a 1 mm circle. A reading not kept is
/// mapped afresh ([`inverse_pose`] and [`Pose::jacobian_inverse`]), in place of the oldest;
/// a kept one gives exactly what mapping it again would.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadingMaps {
    entries: [Option<MappedReading>; READING_MAPS],
    next: usize,
    mapped: u64,
}

/// One PSD reading, the loop closed there and J⁻¹.
#[derive(Debug, Clone, Copy, PartialEq)]
struct MappedReading {
    counts: [i64; 2],
    pose: Pose,
    j_inv: Matrix2<f64>,
}

impl ReadingMaps {
    /// The loop closed at the PSD reading `counts` and its J⁻¹; None where the nominal robot
    /// cannot reach the reading or is singular there (not kept).
    pub fn at(
        &mut self,
        links: &Links,
        sensor: &SensorParams,
        counts: [i64; 2],
    ) -> Option<(Pose, Matrix2<f64>)> {
        if let Some(kept) = self.entries.iter().flatten().find(|e| e.counts == counts) {
            return Some((kept.pose, kept.j_inv));
        }
        let pose = inverse_pose(links, psd_position(sensor, counts)).ok()?;
        let j_inv = pose.jacobian_inverse(links).ok()?;
        self.mapped += 1;
        self.entries[self.next] = Some(MappedReading {
            counts,
            pose,
            j_inv,
        });
        self.next = (self.next + 1) % READING_MAPS;
        Some((pose, j_inv))
    }

    /// Readings mapped afresh so far.
    pub fn mapped(&self) -> u64 {
        self.mapped
    }
}

/// Counters the observer keeps about its input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ObserverStats {
    pub samples: u64,
    /// Samples whose step index was not the previous one + 1.
    pub skipped: u64,
    /// Samples whose readings could not be mapped (unreachable, non-finite).
    pub rejected: u64,
    pub resets: u64,
    /// Samples that marked a reading invalid (the last valid one was used).
    pub invalid_readings: u64,
}

/// Joint and task DOB on the sensor stream of one robot.
#[derive(Debug, Clone)]
pub struct Observer {
    nominal: RobotParams,
    /// The nominal model, constants computed once.
    dynamics: Dynamics,
    sensor: SensorParams,
    joint_velocity: PseudoDerivative,
    task_velocity: PseudoDerivative,
    /// The loop closed at the encoder angles, from the last sample's unit vectors.
    encoder_pose: CarriedPose,
    reading_maps: ReadingMaps,
    joint: DobFilter,
    task: DobFilter,
    last_seq: Option<u64>,
    warm: bool,
    stats: ObserverStats,
    /// The last valid reading of each sensor (an invalid one is never measured with).
    last_valid: LastValid,
    /// What the model evaluations run compiled for.
    isa: Isa,
}

impl Observer {
    pub fn new(nominal: RobotParams, sensor: SensorParams, control: &ControlParams) -> Self {
        let ts = control.period_s();
        Observer {
            nominal,
            dynamics: Dynamics::new(&nominal),
            sensor,
            joint_velocity: PseudoDerivative::new(control.velocity_filter_rad_s, ts),
            task_velocity: PseudoDerivative::new(control.velocity_filter_rad_s, ts),
            encoder_pose: CarriedPose::default(),
            reading_maps: ReadingMaps::default(),
            joint: DobFilter::new(control.dob_gain_rad_s, ts),
            task: DobFilter::new(control.dob_gain_rad_s, ts),
            last_seq: None,
            warm: false,
            stats: ObserverStats::default(),
            last_valid: LastValid::default(),
            isa: Isa::detect(),
        }
    }

    pub fn from_config(config: &Config) -> Self {
        Observer::new(config.robot, config.sensors, &config.control)
    }

    /// Runs the model evaluations compiled for `isa` from now on (the detected one by default).
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = isa;
    }

    pub fn stats(&self) -> ObserverStats {
        ObserverStats {
            invalid_readings: self.last_valid.invalid,
            ..self.stats
        }
    }

    /// Estimate(k) from Sensors(k).
    pub fn step(&mut self, sensors: &Sensors) -> Estimate {
        self.stats.samples += 1;
        let seq = sensors.header.seq;
        let contiguous = self
            .last_seq
            .is_some_and(|last| seq == last.wrapping_add(1));
        if self.last_seq.is_some() && !contiguous {
            self.stats.skipped += 1;
            self.restart_filters();
        }
        self.last_seq = Some(seq);

        let isa = self.isa;
        let result = isa.run(|| self.update(sensors));
        let valid = match result {
            Some(()) => {
                let ok = self
                    .joint
                    .estimate()
                    .iter()
                    .chain(self.task.estimate().iter())
                    .all(|v| v.is_finite());
                if !ok {
                    self.stats.resets += 1;
                    self.reset();
                }
                ok && self.warm
            }
            None => {
                self.stats.rejected += 1;
                self.restart_filters();
                false
            }
        };
        // The first sample only starts the velocity filters.
        self.warm = result.is_some();
        Estimate {
            header: Header::new(seq, sensors.header.stamp_ns).in_epoch(sensors.header.epoch),
            valid,
            joint_disturbance_nm: self.joint.estimate().into(),
            task_disturbance_n: self.task.estimate().into(),
        }
    }

    fn restart_filters(&mut self) {
        self.joint_velocity.reset();
        self.task_velocity.reset();
        self.joint.hold();
        self.task.hold();
        self.warm = false;
    }

    /// Full reset: estimates back to zero.
    pub fn reset(&mut self) {
        self.restart_filters();
        self.joint.reset();
        self.task.reset();
        self.last_seq = None;
        // Readings of the old run are no stand-in for the new one's.
        self.last_valid.forget();
    }

    /// Always inlined, into [`Isa::run`]'s copy.
    #[inline(always)]
    fn update(&mut self, sensors: &Sensors) -> Option<()> {
        let robot = &self.nominal;
        let n = robot.gear_ratio;
        let applied = Vector2::from(sensors.applied_current_a);
        if !applied.iter().all(|i| i.is_finite()) {
            return None;
        }
        let torque = n * robot.torque_constant_nm_per_a * applied;

        // Joint space, on the encoder angles.
        let (encoder_counts, psd_counts) = self.last_valid.counts(sensors);
        let q = encoder_angles(&self.sensor, robot.gear_ratio, encoder_counts);
        let qd = self.joint_velocity.update(q);
        let pose = self.encoder_pose.at(&robot.links, q).ok()?;
        let terms = self.dynamics.evaluate_at(&pose, qd);
        self.joint
            .update(torque - terms.bias - terms.gravity, &terms.mass, qd);

        // Task space, on the PSD reading; the nominal configuration of the measured point gives J.
        let x = psd_position(&self.sensor, psd_counts);
        let xd = self.task_velocity.update(x);
        let (pose_x, j_inv) = self
            .reading_maps
            .at(&robot.links, &self.sensor, psd_counts)?;
        let terms_x = self.dynamics.evaluate_at(&pose_x, j_inv * xd);
        let task = terms_x.task_space_with(j_inv);
        let force = task.jacobian_inverse.transpose() * torque;
        self.task
            .update(force - task.bias - task.gravity, &task.mass, xd);
        Some(())
    }
}

/// Mass matrix of the nominal model at `q` (a convenience for callers sizing gains).
pub fn nominal_mass(robot: &RobotParams, q: Vector2<f64>) -> Option<Matrix2<f64>> {
    dynamics::evaluate(robot, q, Vector2::zeros())
        .ok()
        .map(|t| t.mass)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dob_recovers_a_constant_disturbance_on_a_double_integrator() {
        // 1-DOF per axis: M v̇ = u + d_true with d_true unknown; the DOB sees u and v.
        let ts = 1e-4;
        let m = Matrix2::from_diagonal(&Vector2::new(1e-5, 2e-5));
        let d_true = Vector2::new(-3e-4, 1e-4);
        let mut dob = DobFilter::new(628.0, ts);
        let mut v = Vector2::zeros();
        let u = Vector2::new(1e-4, 0.0);
        for _ in 0..200 {
            v += ts * m.try_inverse().unwrap() * (u + d_true);
            dob.update(u, &m, v);
        }
        // After 20 ms ≫ 1/g the estimate is d of eq. 23 (Mn v̇ + d = u), here d = −d_true.
        let est = dob.estimate();
        assert!(
            (est + d_true).norm() < 0.02 * d_true.norm(),
            "d̂ = {est}, d = {d_true}"
        );
    }

    #[test]
    fn reading_maps_give_what_mapping_afresh_gives() {
        let cfg = Config::default_config().unwrap();
        let (links, sensor) = (cfg.robot.links, cfg.sensors);
        let fresh = |counts: [i64; 2]| {
            let pose = inverse_pose(&links, psd_position(&sensor, counts)).unwrap();
            (pose, pose.jacobian_inverse(&links).unwrap())
        };
        let mut maps = ReadingMaps::default();
        // Five readings around the work point, then the last four again, then the first.
        let readings: Vec<[i64; 2]> = (0..5).map(|i| [15_000 + i, 65_000 - i]).collect();
        for (k, &counts) in readings.iter().enumerate() {
            assert_eq!(maps.at(&links, &sensor, counts), Some(fresh(counts)));
            assert_eq!(maps.mapped(), k as u64 + 1);
        }
        // The fifth took the first one's place: the next four are kept, the first is not.
        for &counts in &readings[1..] {
            assert_eq!(maps.at(&links, &sensor, counts), Some(fresh(counts)));
        }
        assert_eq!(maps.mapped(), 5);
        assert_eq!(
            maps.at(&links, &sensor, readings[0]),
            Some(fresh(readings[0]))
        );
        assert_eq!(maps.mapped(), 6);
        // Out of reach: None, and nothing kept.
        assert_eq!(maps.at(&links, &sensor, [10_000_000, 0]), None);
        assert_eq!(maps.at(&links, &sensor, [10_000_000, 0]), None);
        assert_eq!(maps.mapped(), 6);
    }

    #[test]
    fn hold_keeps_the_estimate() {
        let mut dob = DobFilter::new(628.0, 1e-4);
        let m = Matrix2::identity() * 1e-5;
        for _ in 0..100 {
            dob.update(Vector2::new(1e-4, 0.0), &m, Vector2::zeros());
        }
        let before = dob.estimate();
        dob.hold();
        let after = dob.update(Vector2::new(1e-4, 0.0), &m, Vector2::zeros());
        assert!(
            (after - before).norm() < 1e-3 * before.norm().max(1e-12) + 1e-7,
            "{before} {after}"
        );
    }

    #[test]
    fn skipped_samples_are_counted_and_never_nan() {
        let c = Config::default_config().unwrap();
        let mut obs = Observer::from_config(&c);
        let mut s = Sensors {
            header: Header::new(0, 0),
            encoder_counts: [628, 395],
            psd_counts: [15_000, 65_000],
            applied_current_a: [0.01, -0.01],
            flags: 0,
        };
        let first = obs.step(&s);
        assert!(!first.valid);
        s.header.seq = 1;
        assert!(obs.step(&s).valid);
        s.header.seq = 5;
        let gap = obs.step(&s);
        assert!(!gap.valid);
        assert_eq!(obs.stats().skipped, 1);
        s.header.seq = 6;
        s.psd_counts = [900_000, 0]; // unreachable point
        let bad = obs.step(&s);
        assert!(!bad.valid && bad.task_disturbance_n.iter().all(|v| v.is_finite()));
        s.applied_current_a = [f64::NAN, 0.0];
        s.header.seq = 7;
        let nan = obs.step(&s);
        assert!(!nan.valid && nan.joint_disturbance_nm.iter().all(|v| v.is_finite()));
        assert_eq!(obs.stats().rejected, 2);
    }
}
