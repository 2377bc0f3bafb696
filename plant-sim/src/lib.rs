//! The simulated pantograph: truth dynamics with the *actual* parameters, the current amplifier,
//! and the emulated encoder and PSD.
//!
//! [`Plant`] is a sans-I/O step type. One call to [`Plant::step`] holds a command for one control
//! period (zero-order hold) and integrates the truth with RK4 on sub-steps. The readings of the
//! new step are sampled at the end of `step` and served by [`Plant::sensors`], so reading them
//! twice gives the same values and the noise sequence depends only on the seed and step count.

/// A waiting lockstep plant republishes its last sample this often, so that a subscriber that
/// joins while it waits (a recorder, a viewer) has the sample the next step answers.
pub const REPUBLISH: std::time::Duration = std::time::Duration::from_millis(200);

#[cfg(feature = "node")]
pub mod cli;
pub mod drive;
#[cfg(feature = "node")]
pub mod node;
pub mod safety;

use nalgebra::Vector2;
use panto_model::dynamics::{self, Dynamics};
use panto_model::isa::Isa;
use panto_model::kinematics::{
    self, close_loop, forward, rotate_units, FkBranch, KinematicsError, Pose, RESYNC_STEPS,
};
use panto_model::params::PlantParams;
use panto_model::sensors;
use panto_model::{Config, RobotParams, SensorParams};
use panto_protocol::{sensor_flags, Command, Header, Sensors, Truth};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Joint rate below which the mechanism counts as at rest (about 1 µm/s at the end effector).
pub const REST_RAD_S: f64 = 1.0e-5;
/// Joint rate beyond which a sub-step counts as a numerical blow-up (next to a singularity), not
/// motion: refused like a loop that cannot close. About 10⁴ rpm, two orders above anything the
/// amplifier can drive in this workspace.
pub const MAX_JOINT_RATE_RAD_S: f64 = 1.0e3;
/// Why a plant cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("initial configuration: {0}")]
    Initial(KinematicsError),
    #[error("sensors.psd_noise_m: {0}")]
    Noise(String),
}

/// Counters a plant keeps about itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantStats {
    pub steps: u64,
    /// Steps in which the amplifier clipped a current.
    pub saturated_steps: u64,
    /// Steps refused (non-finite command or state, loop could not close): braked instead.
    pub refused_steps: u64,
    /// Steps braked on request (watchdog).
    pub braked_steps: u64,
}

/// How the truth is integrated: the same RK4 on the same sub-steps either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Integrator {
    /// The loop closed from unit vectors rotated by each stage's increment (no trigonometry
    /// but in every [`RESYNC_STEPS`]th period's sample), the model from [`Dynamics`], M q̈ = rhs
    /// by Cramer's rule.
    #[default]
    Fast,
    /// The textbook form, the reference the fast one is checked and measured against:
    /// `sin_cos` at every stage, the model's free functions and a matrix inverse.
    Textbook,
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct Plant {
    integrator: Integrator,
    /// What the sub-steps run compiled for.
    isa: Isa,
    robot: RobotParams,
    /// The truth's model, constants computed once.
    dynamics: Dynamics,
    sensor: SensorParams,
    period_s: f64,
    substeps: u32,
    q: Vector2<f64>,
    qd: Vector2<f64>,
    /// The loop closed at `q`, None if it cannot close there; the sub-steps of the next period
    /// start from its unit vectors.
    pose: Option<Pose>,
    k: u64,
    applied_current_a: Vector2<f64>,
    applied_torque_nm: Vector2<f64>,
    flags: u32,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    reading: Sensors,
    stats: PlantStats,
    epoch: u32,
}

impl Plant {
    /// A plant at rest at joint angles `q0`, with `robot` as the truth.
    pub fn new(
        robot: RobotParams,
        sensor: SensorParams,
        plant: PlantParams,
        period_s: f64,
        q0: Vector2<f64>,
        seed: u64,
    ) -> Result<Plant, PlantError> {
        let pose = forward(&robot.links, q0).map_err(PlantError::Initial)?;
        let noise =
            Normal::new(0.0, sensor.psd_noise_m).map_err(|e| PlantError::Noise(e.to_string()))?;
        let mut plant = Plant {
            integrator: Integrator::Fast,
            isa: Isa::detect(),
            robot,
            dynamics: Dynamics::new(&robot),
            sensor,
            period_s,
            substeps: plant.integration_substeps.max(1),
            q: q0,
            qd: Vector2::zeros(),
            pose: Some(pose),
            k: 0,
            applied_current_a: Vector2::zeros(),
            applied_torque_nm: Vector2::zeros(),
            flags: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            noise,
            reading: Sensors {
                header: Header::new(0, 0),
                encoder_counts: [0; 2],
                psd_counts: [0; 2],
                applied_current_a: [0.0; 2],
                flags: 0,
            },
            stats: PlantStats::default(),
            epoch: 0,
        };
        plant.sample(None);
        Ok(plant)
    }

    /// The configured truth (`config.actual_robot()`) at rest with its end effector at
    /// `position_m`.
    pub fn from_config(
        config: &Config,
        position_m: [f64; 2],
        seed: u64,
    ) -> Result<Plant, PlantError> {
        let robot = config.actual_robot();
        let q0 = kinematics::inverse(&robot.links, Vector2::from(position_m))
            .map_err(PlantError::Initial)?;
        Plant::new(
            robot,
            config.sensors,
            config.plant,
            config.control.period_s(),
            q0,
            seed,
        )
    }

    /// Integrates the truth with `integrator` from now on.
    pub fn set_integrator(&mut self, integrator: Integrator) {
        self.integrator = integrator;
    }

    /// Runs the sub-steps compiled for `isa` from now on (the detected one by default).
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = isa;
    }

    /// Stamps `epoch` on every sample from now on (the run a reset started).
    pub fn set_epoch(&mut self, epoch: u32) {
        self.epoch = epoch;
        self.reading.header.epoch = epoch;
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Step index k of the current state.
    pub fn step_index(&self) -> u64 {
        self.k
    }

    pub fn stats(&self) -> PlantStats {
        self.stats
    }

    /// Readings at the current step.
    pub fn sensors(&self) -> Sensors {
        self.reading
    }

    /// Exact state at the current step (evaluation only).
    pub fn truth(&self) -> Truth {
        let position = self
            .pose
            .map_or(Vector2::repeat(f64::NAN), |p| p.position_m);
        Truth {
            header: self.reading.header,
            q_rad: self.q.into(),
            qd_rad_s: self.qd.into(),
            position_m: position.into(),
            torque_nm: self.applied_torque_nm.into(),
        }
    }

    /// True while a joint turns faster than `REST_RAD_S`.
    pub fn is_moving(&self) -> bool {
        self.qd.amax() > REST_RAD_S
    }

    /// Joint angles and rates of the truth.
    pub fn state(&self) -> (Vector2<f64>, Vector2<f64>) {
        (self.q, self.qd)
    }

    /// Holds `command` for one period and advances to step k + 1.
    #[inline]
    pub fn step(&mut self, command: &Command) {
        self.apply(command.current_a);
    }

    /// Holds the currents `current_a` for one period (clipped to the amplifier's limit; a
    /// non-finite one refused and braked) and advances to step k + 1.
    pub fn apply(&mut self, current_a: [f64; 2]) {
        let requested = Vector2::from(current_a);
        if requested.iter().all(|i| i.is_finite()) {
            let limit = self.robot.current_limit_a;
            let clipped = requested.map(|i| i.clamp(-limit, limit));
            self.flags = if clipped != requested {
                self.stats.saturated_steps += 1;
                sensor_flags::CURRENT_SATURATED
            } else {
                0
            };
            self.advance(clipped);
        } else {
            self.stats.refused_steps += 1;
            self.flags = sensor_flags::STEP_REFUSED;
            self.advance(Vector2::zeros());
        }
    }

    /// Advances one period at zero current, as commanded: a controller's `stop` while the
    /// mechanism moves (lockstep: the plant coasts to rest on the controller's behalf).
    pub fn coast(&mut self) {
        self.flags = 0;
        self.advance(Vector2::zeros());
    }

    /// Advances one period with zero torque (the watchdog's brake) and flags it.
    pub fn brake(&mut self) {
        self.stats.braked_steps += 1;
        self.flags = sensor_flags::WATCHDOG_BRAKE;
        self.advance(Vector2::zeros());
    }

    fn advance(&mut self, current_a: Vector2<f64>) {
        let torque = self.robot.gear_ratio * self.robot.torque_constant_nm_per_a * current_a;
        let h = self.period_s / f64::from(self.substeps);
        // What the sample of step k + 1 reports.
        self.applied_current_a = current_a;
        self.applied_torque_nm = torque;
        self.k += 1;
        self.stats.steps += 1;
        let isa = self.isa;
        match self.integrator {
            Integrator::Textbook => self.integrate(h, |plant, _| plant.rk4_textbook(h, torque)),
            Integrator::Fast if isa.is_baseline() => {
                self.integrate(h, |plant, units| plant.rk4_outlined(h, torque, units?))
            }
            Integrator::Fast => {
                isa.run(|| self.integrate(h, |plant, units| plant.rk4(h, torque, units?)))
            }
        }
    }

    /// The period's sub-steps of length `h` by `sub_step` (given e(q1), e(q4) carried along,
    /// or the error that the loop could not close at the start), then the sample. Always
    /// inlined: into [`Isa::run`]'s copy with [`Self::rk4`].
    #[inline(always)]
    fn integrate(
        &mut self,
        h: f64,
        sub_step: impl Fn(
            &Plant,
            Result<(Vector2<f64>, Vector2<f64>), KinematicsError>,
        ) -> Result<(Vector2<f64>, Vector2<f64>), KinematicsError>,
    ) {
        let start = (self.q, self.qd);
        let mut units = self.pose.map(|p| (p.e_q1, p.e_q4));
        // Finite, not a blow-up, and a plausible change of angle: by comparisons alone, which
        // are false on NaN and ∞ (`self.q` is finite: it only takes states that pass here).
        let max_turn = MAX_JOINT_RATE_RAD_S * h;
        let plausible = |q: Vector2<f64>, qd: Vector2<f64>, last: Vector2<f64>| {
            (0..2)
                .all(|i| qd[i].abs() <= MAX_JOINT_RATE_RAD_S && (q[i] - last[i]).abs() <= max_turn)
        };
        for _ in 0..self.substeps {
            let open = KinematicsError::LoopOpen {
                q1: self.q[0],
                q4: self.q[1],
            };
            match sub_step(self, units.ok_or(open)) {
                Ok((q, qd)) if plausible(q, qd, self.q) => {
                    units = units.map(|u| rotate_units(u.0, u.1, q - self.q));
                    self.q = q;
                    self.qd = qd;
                }
                _ => {
                    // The mechanism cannot go there: it stops at the last valid state.
                    self.stats.refused_steps += 1;
                    self.flags |= sensor_flags::STEP_REFUSED;
                    self.q = start.0;
                    self.qd = Vector2::zeros();
                    units = None;
                    break;
                }
            }
        }
        // The textbook form samples from sin_cos too.
        self.sample(units.filter(|_| self.integrator == Integrator::Fast));
    }

    /// q̈ of the truth at (q, q̇) under joint torque τ; `units` are e(q1), e(q4). Always
    /// inlined in [`Self::rk4`]: a call per stage passes the state through memory (measured:
    /// 580 more instructions per closed-loop step).
    #[inline(always)]
    fn acceleration(
        &self,
        q: Vector2<f64>,
        units: (Vector2<f64>, Vector2<f64>),
        qd: Vector2<f64>,
        torque: Vector2<f64>,
    ) -> Result<Vector2<f64>, KinematicsError> {
        let pose = close_loop(&self.robot.links, q, units.0, units.1, FkBranch::Left)?;
        let t = self.dynamics.evaluate_at(&pose, qd);
        let rhs = torque - t.bias - t.gravity - self.dynamics.friction(qd);
        // M q̈ = rhs by Cramer's rule: M is 2×2 and positive definite wherever the loop closes.
        let m = &t.mass;
        let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
        let inv_det = 1.0 / det;
        // det > 0 and finite, by two comparisons: 1/det is 0 at det = ∞. (`is_finite` compiles to
        // a bit test in the integer registers: 25 instructions a stage, 400 a closed-loop step.)
        if !(det > 0.0 && inv_det > 0.0) {
            return Err(KinematicsError::Singular {
                measure: "det M",
                value: det,
            });
        }
        Ok(Vector2::new(
            (m[(1, 1)] * rhs[0] - m[(0, 1)] * rhs[1]) * inv_det,
            (m[(0, 0)] * rhs[1] - m[(1, 0)] * rhs[0]) * inv_det,
        ))
    }

    /// [`Self::rk4`] in a function of its own, for the baseline: inside `advance` the four
    /// stages leave fewer registers to the compiler (measured: 330 more instructions per
    /// closed-loop step).
    #[inline(never)]
    fn rk4_outlined(
        &self,
        h: f64,
        torque: Vector2<f64>,
        units: (Vector2<f64>, Vector2<f64>),
    ) -> Result<(Vector2<f64>, Vector2<f64>), KinematicsError> {
        self.rk4(h, torque, units)
    }

    /// One RK4 sub-step from the current state, whose e(q1), e(q4) are `units`. The stages'
    /// unit vectors are those rotated by the stage's angle increment (exact by Sterbenz's
    /// lemma for nearby angles): no trigonometry inside the sub-step. Always inlined, into
    /// [`Self::rk4_outlined`] or the [`Isa`]'s copy.
    #[inline(always)]
    fn rk4(
        &self,
        h: f64,
        torque: Vector2<f64>,
        units: (Vector2<f64>, Vector2<f64>),
    ) -> Result<(Vector2<f64>, Vector2<f64>), KinematicsError> {
        let (q, v) = (self.q, self.qd);
        let at = |qs: Vector2<f64>| rotate_units(units.0, units.1, qs - q);
        let a1 = self.acceleration(q, units, v, torque)?;
        let (q2, v2) = (q + 0.5 * h * v, v + 0.5 * h * a1);
        let a2 = self.acceleration(q2, at(q2), v2, torque)?;
        let (q3, v3) = (q + 0.5 * h * v2, v + 0.5 * h * a2);
        let a3 = self.acceleration(q3, at(q3), v3, torque)?;
        let (q4, v4) = (q + h * v3, v + h * a3);
        let a4 = self.acceleration(q4, at(q4), v4, torque)?;
        let q_next = q + h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4);
        let v_next = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        Ok((q_next, v_next))
    }

    /// One RK4 sub-step as a textbook writes it ([`Integrator::Textbook`]). Never inlined:
    /// the fast path's code stays as it is without it.
    #[inline(never)]
    fn rk4_textbook(
        &self,
        h: f64,
        torque: Vector2<f64>,
    ) -> Result<(Vector2<f64>, Vector2<f64>), KinematicsError> {
        let robot = &self.robot;
        let accel = |q: Vector2<f64>, qd: Vector2<f64>| {
            let t = dynamics::evaluate(robot, q, qd)?;
            let inverse = t.mass.try_inverse().ok_or(KinematicsError::Singular {
                measure: "det M",
                value: t.mass.determinant(),
            })?;
            Ok::<_, KinematicsError>(
                inverse * (torque - t.bias - t.gravity - dynamics::friction(robot, qd)),
            )
        };
        let (q, v) = (self.q, self.qd);
        let a1 = accel(q, v)?;
        let v2 = v + 0.5 * h * a1;
        let a2 = accel(q + 0.5 * h * v, v2)?;
        let v3 = v + 0.5 * h * a2;
        let a3 = accel(q + 0.5 * h * v2, v3)?;
        let v4 = v + h * a3;
        let a4 = accel(q + h * v3, v4)?;
        Ok((
            q + h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4),
            v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
        ))
    }

    /// Samples the encoder and the PSD at the current state; `units` are e(q1), e(q4) as the
    /// sub-steps carried them to it (used but every [`RESYNC_STEPS`]th step), None to close the
    /// loop from `sin_cos`.
    #[inline(always)]
    fn sample(&mut self, units: Option<(Vector2<f64>, Vector2<f64>)>) {
        let encoder = sensors::encoder_counts(&self.sensor, self.robot.gear_ratio, self.q);
        let links = &self.robot.links;
        self.pose = match units {
            Some((e1, e4)) if self.k % RESYNC_STEPS != 0 => {
                close_loop(links, self.q, e1, e4, FkBranch::Left).ok()
            }
            _ => forward(links, self.q).ok(),
        };
        let position = self.pose.map_or(Vector2::zeros(), |p| p.position_m);
        // One draw per axis, x first, as the seed's sequence has always been read.
        let noise = [0, 1].map(|_| {
            if self.sensor.psd_noise_m > 0.0 {
                self.noise.sample(&mut self.rng)
            } else {
                0.0
            }
        });
        let psd = sensors::psd_counts(&self.sensor, position, noise);
        let stamp_ns = (self.k as f64 * self.period_s * 1e9).round() as u64;
        self.reading = Sensors {
            header: Header::new(self.k, stamp_ns).in_epoch(self.epoch),
            encoder_counts: encoder,
            psd_counts: psd,
            applied_current_a: self.applied_current_a.into(),
            flags: self.flags,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_model::dynamics::{self, kinetic_energy, potential_energy};
    use panto_model::params::Plane;

    fn config() -> Config {
        Config::default_config().unwrap()
    }

    fn command(current: [f64; 2]) -> Command {
        Command {
            header: Header::new(0, 0),
            current_a: current,
            estimate_seq: None,
        }
    }

    fn energy(plant: &Plant) -> f64 {
        let (q, qd) = plant.state();
        let t = dynamics::evaluate(&plant.robot, q, qd).unwrap();
        kinetic_energy(&t, qd) + potential_energy(&plant.robot, &t.pose)
    }

    /// Coasts for `steps` periods from a moving start; energy drift relative to the largest
    /// kinetic energy seen must stay below 1e-6.
    fn conserves_energy(plane: Plane, steps: u32) {
        let c = config();
        let mut robot = c.actual_robot();
        robot.coulomb_friction_nm = 0.0;
        robot.viscous_friction_nm_s_per_rad = 0.0;
        robot.plane = plane;
        let q0 = kinematics::inverse(&robot.links, Vector2::new(0.015, 0.065)).unwrap();
        let mut plant = Plant::new(robot, c.sensors, c.plant, c.control.period_s(), q0, 1).unwrap();
        plant.qd = Vector2::new(0.15, -0.1);
        let e0 = energy(&plant);
        let mut scale: f64 = 0.0;
        let mut drift: f64 = 0.0;
        for _ in 0..steps {
            plant.step(&command([0.0, 0.0]));
            let (q, qd) = plant.state();
            scale = scale.max(kinetic_energy(
                &dynamics::evaluate(&robot, q, qd).unwrap(),
                qd,
            ));
            drift = drift.max((energy(&plant) - e0).abs());
        }
        assert_eq!(plant.stats().refused_steps, 0, "left the workspace");
        assert!(
            drift / scale < 1e-6,
            "{plane:?}: relative energy drift {:e}",
            drift / scale
        );
        // It really moved, and the coupling really exchanged energy between the joints.
        assert!(
            (plant.state().0 - q0).norm() > 0.01,
            "{}",
            plant.state().0 - q0
        );
    }

    /// The sub-steps without trigonometry against the textbook RK4 (sin_cos and a matrix
    /// inverse at every stage), driven hard enough to swing the joints, in a vertical plane.
    #[test]
    fn stepping_matches_rk4_with_trigonometry_at_every_stage() {
        let mut c = config();
        c.robot.plane = Plane::Vertical;
        let mut plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        let mut textbook = plant.clone();
        textbook.set_integrator(Integrator::Textbook);
        for k in 0..400 {
            let current = [0.2 * (f64::from(k) * 0.05).sin(), -0.15];
            plant.step(&command(current));
            textbook.step(&command(current));
            let ((pq, pv), (q, v)) = (plant.state(), textbook.state());
            assert!((pq - q).amax() < 1e-12, "step {k}: q {pq} vs {q}");
            assert!(
                (pv - v).amax() < 1e-9 * v.amax().max(1.0),
                "step {k}: q̇ {pv} vs {v}"
            );
        }
        assert!(textbook.state().1.amax() > 1.0, "the joints barely moved");
        assert_eq!(plant.stats().refused_steps, 0);
        assert_eq!(textbook.stats().refused_steps, 0);
    }

    #[test]
    fn energy_is_conserved_without_friction_or_torque() {
        // One second in the horizontal plane (docs/control.md §3).
        conserves_energy(Plane::Horizontal, 10_000);
        // In a vertical plane the free robot falls to the workspace boundary within ~0.1 s.
        conserves_energy(Plane::Vertical, 500);
    }

    #[test]
    fn friction_brings_the_robot_to_rest() {
        let c = config();
        let mut plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        plant.qd = Vector2::new(0.05, -0.05);
        for _ in 0..5_000 {
            plant.brake();
        }
        assert!(plant.state().1.norm() < 1e-3, "{}", plant.state().1);
        assert_eq!(plant.stats().braked_steps, 5_000);
        assert_ne!(plant.sensors().flags & sensor_flags::WATCHDOG_BRAKE, 0);
    }

    #[test]
    fn amplifier_saturates_and_reports_it() {
        let c = config();
        let mut plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        plant.step(&command([5.0, -0.1]));
        let s = plant.sensors();
        assert_eq!(s.applied_current_a, [c.robot.current_limit_a, -0.1]);
        assert_ne!(s.flags & sensor_flags::CURRENT_SATURATED, 0);
        assert_eq!(plant.stats().saturated_steps, 1);
    }

    #[test]
    fn non_finite_command_is_refused_and_never_integrated() {
        let c = config();
        let mut plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        plant.step(&command([f64::NAN, 0.0]));
        plant.step(&command([f64::INFINITY, 0.0]));
        let truth = plant.truth();
        assert!(truth
            .q_rad
            .iter()
            .chain(truth.position_m.iter())
            .all(|v| v.is_finite()));
        assert_eq!(plant.stats().refused_steps, 2);
        assert_eq!(plant.sensors().applied_current_a, [0.0, 0.0]);
    }

    #[test]
    fn driving_into_the_workspace_boundary_stops_at_a_valid_state() {
        let c = config();
        let mut plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        for _ in 0..20_000 {
            plant.step(&command([1.0, -1.0]));
        }
        let t = plant.truth();
        assert!(t.position_m.iter().all(|v| v.is_finite()), "{t:?}");
    }

    #[test]
    fn encoder_and_psd_emulation() {
        let mut c = config();
        c.sensors.psd_noise_m = 0.0;
        c.sensors.encoder_homing_offset_counts = [100, -100];
        let plant = Plant::from_config(&c, [0.015, 0.065], 1).unwrap();
        let s = plant.sensors();
        let (q, _) = plant.state();
        let per = std::f64::consts::TAU / 2048.0;
        assert_eq!(s.encoder_counts[0], (q[0] / per).floor() as i64 + 100);
        assert_eq!(s.encoder_counts[1], (q[1] / per).floor() as i64 - 100);
        assert_eq!(s.psd_counts, [15_000, 65_000]);
    }

    #[test]
    fn psd_noise_is_seeded_and_about_sigma() {
        let c = config();
        let run = |seed| {
            let mut plant = Plant::from_config(&c, [0.0150004, 0.0650004], seed).unwrap();
            let mut xs = Vec::new();
            for _ in 0..2000 {
                plant.brake();
                xs.push(plant.sensors().psd_counts[0]);
            }
            xs
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
        // x = 15000.4 µm with σ = 0.3 µm: mostly 15000, sometimes 15001.
        let xs = run(7);
        let ones = xs.iter().filter(|&&x| x == 15_001).count();
        assert!(xs.iter().all(|&x| (14_999..=15_002).contains(&x)));
        assert!(ones > 200 && ones < 900, "{ones}");
    }
}
