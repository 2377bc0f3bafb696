//! Parameters of the robot, its uncertainty, the sensors and the controller, and the TOML file
//! that holds them (`deploy/robot.toml` is the shipped default).
//!
//! The file is the single source of every number: nothing has a silent default, so a missing
//! key is an error naming it, an unknown key (a typo) is an error naming it, and every value is
//! checked for range and finiteness with an error naming its dotted path (`robot.links.l2_m`).

use std::path::Path;

use serde::{Deserialize, Serialize};

mod cpuset;
mod limits;
mod toml_error;

pub use cpuset::CpuSet;
pub use limits::LimitParams;
use toml_error::parse_error;

/// The shipped default configuration, embedded so the binaries run without any file.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../deploy/robot.toml");

/// deploy/paper-gains.toml: the shipped configuration with the paper's control gains.
pub const PAPER_GAINS_TOML: &str = include_str!("../../../deploy/paper-gains.toml");

/// Link lengths of the five-bar: l0 is the base (A1 to A4), l1 and l4 the proximal links driven
/// by the motors, l2 and l3 the distal links meeting at the end effector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Links {
    pub l0_m: f64,
    pub l1_m: f64,
    pub l2_m: f64,
    pub l3_m: f64,
    pub l4_m: f64,
}

impl Links {
    /// The paper's nominal links (Table I).
    pub const PAPER: Links = Links {
        l0_m: 0.030,
        l1_m: 0.040,
        l2_m: 0.040,
        l3_m: 0.040,
        l4_m: 0.040,
    };

    pub fn as_array(&self) -> [f64; 5] {
        [self.l0_m, self.l1_m, self.l2_m, self.l3_m, self.l4_m]
    }

    /// These links with per-link errors `delta_m` (l0..l4) added.
    pub fn perturbed(&self, delta_m: [f64; 5]) -> Links {
        Links {
            l0_m: self.l0_m + delta_m[0],
            l1_m: self.l1_m + delta_m[1],
            l2_m: self.l2_m + delta_m[2],
            l3_m: self.l3_m + delta_m[3],
            l4_m: self.l4_m + delta_m[4],
        }
    }
}

/// Plane of motion: gravity acts on the mechanism only in a vertical plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Plane {
    Horizontal,
    /// Gravity along −y.
    Vertical,
}

/// Kinematic and dynamic parameters of one pantograph (nominal, or the simulated truth).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotParams {
    pub links: Links,
    /// Masses of links 1..4 (uniform rods, centre of mass at mid-length).
    pub link_mass_kg: [f64; 4],
    /// Point payload at the end effector.
    pub payload_kg: f64,
    /// Rotor inertia of each motor (paper: 0.4 g·cm²).
    pub rotor_inertia_kgm2: f64,
    /// Gear ratio N between motor and active joint (1 = direct drive).
    pub gear_ratio: f64,
    /// Motor torque constant kt (paper: 8.26 mNm/A).
    pub torque_constant_nm_per_a: f64,
    /// Motor back-EMF constant kb (paper: 0.865 mV/rpm = 8.26e-3 V·s/rad).
    pub back_emf_v_s_per_rad: f64,
    /// The current amplifier saturates at ± this current.
    pub current_limit_a: f64,
    /// Coulomb friction torque τc on each motor shaft.
    pub coulomb_friction_nm: f64,
    /// Viscous friction bv on each motor shaft.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Velocity scale ε of the smooth Coulomb law τc·tanh(ω/ε).
    pub friction_smoothing_rad_s: f64,
    pub plane: Plane,
}

/// How the simulated truth differs from the nominal robot (docs/control.md §2, §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Uncertainty {
    /// Length errors Δl of l0..l4 (manufacturing tolerances).
    pub delta_l_m: [f64; 5],
    /// Actual link masses are the nominal ones times this factor.
    pub mass_scale: f64,
    /// Unmodelled payload added to the nominal one.
    pub extra_payload_kg: f64,
    /// Unmodelled friction added to the nominal friction.
    pub extra_coulomb_friction_nm: f64,
    pub extra_viscous_friction_nm_s_per_rad: f64,
    /// Actual torque constant is the nominal one times this factor.
    pub torque_constant_scale: f64,
}

impl Uncertainty {
    /// No uncertainty at all: the truth equals the nominal model.
    pub const NONE: Uncertainty = Uncertainty {
        delta_l_m: [0.0; 5],
        mass_scale: 1.0,
        extra_payload_kg: 0.0,
        extra_coulomb_friction_nm: 0.0,
        extra_viscous_friction_nm_s_per_rad: 0.0,
        torque_constant_scale: 1.0,
    };

    /// The actual robot: `nominal` with these errors applied.
    pub fn apply(&self, nominal: &RobotParams) -> RobotParams {
        RobotParams {
            links: nominal.links.perturbed(self.delta_l_m),
            link_mass_kg: nominal.link_mass_kg.map(|m| m * self.mass_scale),
            payload_kg: nominal.payload_kg + self.extra_payload_kg,
            coulomb_friction_nm: nominal.coulomb_friction_nm + self.extra_coulomb_friction_nm,
            viscous_friction_nm_s_per_rad: nominal.viscous_friction_nm_s_per_rad
                + self.extra_viscous_friction_nm_s_per_rad,
            torque_constant_nm_per_a: nominal.torque_constant_nm_per_a * self.torque_constant_scale,
            ..*nominal
        }
    }
}

/// Encoder and PSD (position sensing device) emulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    /// Lines per motor revolution (paper: 512).
    pub encoder_lines: u32,
    /// Quadrature decoding factor (×4).
    pub encoder_quadrature: u32,
    /// Count reported at joint angle zero (homing offset), per joint.
    pub encoder_homing_offset_counts: [i64; 2],
    /// PSD quantisation step (paper: 1 µm).
    pub psd_resolution_m: f64,
    /// Standard deviation of the PSD's Gaussian noise before quantisation.
    pub psd_noise_m: f64,
}

impl SensorParams {
    /// Encoder counts per motor revolution after quadrature decoding.
    pub fn counts_per_rev(&self) -> u32 {
        self.encoder_lines * self.encoder_quadrature
    }

    /// Motor angle of one encoder count.
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / f64::from(self.counts_per_rev())
    }
}

/// Controller, observer and IK-integrator settings (docs/control.md §5–7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlParams {
    /// Control rate; the period Ts is its inverse (default 10 kHz).
    pub rate_hz: f64,
    /// Position gain Kp of q̈ref = q̈d + Kp·e + Kv·ė (joint and task space alike).
    pub kp_per_s2: f64,
    /// Velocity gain Kv.
    pub kv_per_s: f64,
    /// k·Ts of the feedback-stabilised IK integrator (0.2–0.5).
    pub ik_gain_per_step: f64,
    /// DOB cut-off g (paper: 628 rad/s).
    pub dob_gain_rad_s: f64,
    /// Pseudo-derivative cut-off g_lpf (paper: 314 rad/s).
    pub velocity_filter_rad_s: f64,
    /// The controller at step k uses Estimate(k − d).
    pub estimate_delay_steps: u32,
    /// Time for the DOB compensation to fade fully in or out.
    pub dob_fade_s: f64,
    /// Estimates older than this are stale and the compensation fades out.
    pub max_estimate_age_s: f64,
    /// The DOB loop must be stable for every nominal/actual inertia ratio Mn/M in this range.
    pub stability_inertia_ratio: [f64; 2],
    /// Trajectories must keep every singularity sine at or above this.
    pub singularity_min_sin: f64,
    /// Trajectories must keep cond(J) at or below this.
    pub max_jacobian_condition: f64,
}

impl ControlParams {
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// Plant-simulator settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// RK4 sub-steps per control period.
    pub integration_substeps: u32,
    /// Realtime: no fresh command for this many periods => zero torque (brake).
    pub watchdog_periods: u32,
    /// Lockstep: no Command(k) for this long (wall clock) while the robot moves => the
    /// controller is gone; the plant brakes to rest on its own.
    pub step_timeout_s: f64,
}

/// Default circle of the experiments (docs/control.md §1: centred at the work point Pc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryParams {
    pub center_m: [f64; 2],
    pub period_s: f64,
    pub turns: f64,
    /// Duration of the smooth speed ramp at the start and at the end.
    pub ramp_s: f64,
}

/// Real-time options of the node processes: each is applied when the operating system permits
/// and otherwise reported (one warning, and in `status`); the loop then runs without it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeParams {
    /// SCHED_FIFO priority (1..=99) of each node's loop thread; 0: the normal scheduler.
    pub fifo_priority: u8,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) in each node: no page faults in the loop.
    pub lock_memory: bool,
    /// CPUs each node's process is pinned to (its zenoh threads too); empty: any.
    pub plant_cpus: CpuSet,
    pub controller_cpus: CpuSet,
    pub observer_cpus: CpuSet,
    /// The observer's threads at SCHED_IDLE (instead of SCHED_FIFO): they run only on a CPU
    /// the loop leaves idle, so on a host shared with the plant and the controller the
    /// observer never delays their step (it is off the loop's path for d ≥ 1). Left out of
    /// older files: off.
    #[serde(default)]
    pub observer_idle: bool,
}

/// One configuration file: `[robot]` (nominal), `[uncertainty]`, `[sensors]`, `[control]`,
/// `[plant]`, `[trajectory]`, and the optional `[limits]` (defaults when left out) and
/// `[realtime]` (off when left out).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub robot: RobotParams,
    pub uncertainty: Uncertainty,
    pub sensors: SensorParams,
    pub control: ControlParams,
    pub plant: PlantParams,
    pub trajectory: TrajectoryParams,
    #[serde(default)]
    pub limits: LimitParams,
    #[serde(default)]
    pub realtime: RealtimeParams,
}

/// A configuration that cannot be used, with the field or place at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// `value` must be finite and > 0.
fn positive(field: &str, value: f64) -> Result<(), ConfigError> {
    if !value.is_finite() {
        return Err(invalid(
            field,
            format!("must be a finite number, got {value}"),
        ));
    }
    if value <= 0.0 {
        return Err(invalid(field, format!("must be > 0, got {value}")));
    }
    Ok(())
}

/// `value` must be finite and >= 0.
fn non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    if !value.is_finite() {
        return Err(invalid(
            field,
            format!("must be a finite number, got {value}"),
        ));
    }
    if value < 0.0 {
        return Err(invalid(field, format!("must be >= 0, got {value}")));
    }
    Ok(())
}

fn finite(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number, got {value}"),
        ))
    }
}

impl RobotParams {
    /// Checks every value; `section` prefixes the field names in errors.
    pub fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let names = ["l0_m", "l1_m", "l2_m", "l3_m", "l4_m"];
        for (name, value) in names.iter().zip(self.links.as_array()) {
            positive(&format!("{section}.links.{name}"), value)?;
        }
        for (i, m) in self.link_mass_kg.iter().enumerate() {
            non_negative(&format!("{section}.link_mass_kg[{i}]"), *m)?;
        }
        non_negative(&format!("{section}.payload_kg"), self.payload_kg)?;
        non_negative(
            &format!("{section}.rotor_inertia_kgm2"),
            self.rotor_inertia_kgm2,
        )?;
        positive(&format!("{section}.gear_ratio"), self.gear_ratio)?;
        positive(
            &format!("{section}.torque_constant_nm_per_a"),
            self.torque_constant_nm_per_a,
        )?;
        non_negative(
            &format!("{section}.back_emf_v_s_per_rad"),
            self.back_emf_v_s_per_rad,
        )?;
        positive(&format!("{section}.current_limit_a"), self.current_limit_a)?;
        non_negative(
            &format!("{section}.coulomb_friction_nm"),
            self.coulomb_friction_nm,
        )?;
        non_negative(
            &format!("{section}.viscous_friction_nm_s_per_rad"),
            self.viscous_friction_nm_s_per_rad,
        )?;
        positive(
            &format!("{section}.friction_smoothing_rad_s"),
            self.friction_smoothing_rad_s,
        )?;
        let l = &self.links;
        // The two legs must be able to reach each other across the base.
        if l.l0_m >= l.l1_m + l.l2_m + l.l3_m + l.l4_m {
            return Err(invalid(
                &format!("{section}.links.l0_m"),
                "base is longer than both legs together: the loop cannot close",
            ));
        }
        Ok(())
    }
}

impl Config {
    /// The shipped default (`deploy/robot.toml`).
    pub fn default_config() -> Result<Config, ConfigError> {
        Config::from_toml_str(DEFAULT_CONFIG_TOML, "deploy/robot.toml (embedded)")
    }

    /// The shipped configuration with the paper's gains (deploy/paper-gains.toml): what the
    /// paper's figures are reproduced with.
    pub fn paper_gains() -> Result<Config, ConfigError> {
        Config::from_toml_str(PAPER_GAINS_TOML, "deploy/paper-gains.toml (embedded)")
    }

    /// Reads and validates a configuration file.
    /// The file at `path`, or the embedded default configuration when there is none.
    pub fn load_or_default(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            Some(path) => Config::load(path),
            None => Config::default_config(),
        }
    }

    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Config::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| parse_error(text, origin, &e))?;
        config.validate()?;
        Ok(config)
    }

    /// The simulated truth: nominal robot with the configured uncertainty.
    pub fn actual_robot(&self) -> RobotParams {
        self.uncertainty.apply(&self.robot)
    }

    /// Checks every value for finiteness and range, naming the field at fault.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.robot.validate("robot")?;
        let u = &self.uncertainty;
        for (i, d) in u.delta_l_m.iter().enumerate() {
            finite(&format!("uncertainty.delta_l_m[{i}]"), *d)?;
        }
        positive("uncertainty.mass_scale", u.mass_scale)?;
        finite("uncertainty.extra_payload_kg", u.extra_payload_kg)?;
        finite(
            "uncertainty.extra_coulomb_friction_nm",
            u.extra_coulomb_friction_nm,
        )?;
        finite(
            "uncertainty.extra_viscous_friction_nm_s_per_rad",
            u.extra_viscous_friction_nm_s_per_rad,
        )?;
        positive("uncertainty.torque_constant_scale", u.torque_constant_scale)?;
        // The truth must itself be a valid robot (e.g. Δl may not make a length negative).
        self.actual_robot().validate("robot + uncertainty")?;

        let s = &self.sensors;
        if s.encoder_lines == 0 {
            return Err(invalid("sensors.encoder_lines", "must be >= 1"));
        }
        if !matches!(s.encoder_quadrature, 1 | 2 | 4) {
            return Err(invalid("sensors.encoder_quadrature", "must be 1, 2 or 4"));
        }
        positive("sensors.psd_resolution_m", s.psd_resolution_m)?;
        non_negative("sensors.psd_noise_m", s.psd_noise_m)?;

        let c = &self.control;
        positive("control.rate_hz", c.rate_hz)?;
        if c.rate_hz > 1.0e6 {
            return Err(invalid(
                "control.rate_hz",
                format!("{} Hz is above 1 MHz", c.rate_hz),
            ));
        }
        positive("control.kp_per_s2", c.kp_per_s2)?;
        non_negative("control.kv_per_s", c.kv_per_s)?;
        positive("control.ik_gain_per_step", c.ik_gain_per_step)?;
        if c.ik_gain_per_step >= 1.0 {
            return Err(invalid(
                "control.ik_gain_per_step",
                format!(
                    "k·Ts must be < 1 for the IK integrator to converge, got {}",
                    c.ik_gain_per_step
                ),
            ));
        }
        positive("control.dob_gain_rad_s", c.dob_gain_rad_s)?;
        positive("control.velocity_filter_rad_s", c.velocity_filter_rad_s)?;
        if c.estimate_delay_steps > 1000 {
            return Err(invalid("control.estimate_delay_steps", "must be <= 1000"));
        }
        positive("control.dob_fade_s", c.dob_fade_s)?;
        positive("control.max_estimate_age_s", c.max_estimate_age_s)?;
        let [lo, hi] = c.stability_inertia_ratio;
        positive("control.stability_inertia_ratio[0]", lo)?;
        positive("control.stability_inertia_ratio[1]", hi)?;
        if lo > hi {
            return Err(invalid(
                "control.stability_inertia_ratio",
                format!("[{lo}, {hi}] is not an interval"),
            ));
        }
        positive("control.singularity_min_sin", c.singularity_min_sin)?;
        if c.singularity_min_sin >= 1.0 {
            return Err(invalid("control.singularity_min_sin", "must be < 1"));
        }
        positive("control.max_jacobian_condition", c.max_jacobian_condition)?;
        if c.max_jacobian_condition < 1.0 {
            return Err(invalid("control.max_jacobian_condition", "must be >= 1"));
        }

        if self.plant.integration_substeps == 0 || self.plant.integration_substeps > 1000 {
            return Err(invalid("plant.integration_substeps", "must be in 1..=1000"));
        }
        if self.plant.watchdog_periods == 0 {
            return Err(invalid("plant.watchdog_periods", "must be >= 1"));
        }
        positive("plant.step_timeout_s", self.plant.step_timeout_s)?;
        if self.realtime.fifo_priority > 99 {
            return Err(invalid(
                "realtime.fifo_priority",
                "must be 0 (normal scheduling) or a SCHED_FIFO priority in 1..=99",
            ));
        }

        let t = &self.trajectory;
        finite("trajectory.center_m[0]", t.center_m[0])?;
        finite("trajectory.center_m[1]", t.center_m[1])?;
        positive("trajectory.period_s", t.period_s)?;
        positive("trajectory.turns", t.turns)?;
        non_negative("trajectory.ramp_s", t.ramp_s)?;

        self.limits.validate()?;
        Ok(())
    }
}
