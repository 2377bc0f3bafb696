//! What a path may ask of the robot, checked on the nominal model: the workspace and the
//! singularity margins, the end effector's speed and acceleration, the joints' speeds and the
//! motor currents of the feedforward (inverse dynamics along the reference).

use nalgebra::Vector2;
use panto_model::dynamics::Dynamics;
use panto_model::kinematics::{condition_number, inverse_pose, Pose};
use panto_model::{ControlParams, LimitParams, Links, RobotParams};
use panto_protocol::PathPoint;

/// Relative slack of a limit check (rounding of a profile timed exactly at the limit).
pub const SLACK: f64 = 1e-6;

/// The robot a path is planned for and checked against: the nominal model, the singularity
/// margins of `[control]` and the `[limits]`.
#[derive(Debug, Clone)]
pub struct Robot {
    pub params: RobotParams,
    pub control: ControlParams,
    pub limits: LimitParams,
    pub(crate) dynamics: Dynamics,
}

impl Robot {
    pub fn new(params: &RobotParams, control: &ControlParams, limits: &LimitParams) -> Robot {
        Robot {
            params: *params,
            control: *control,
            limits: *limits,
            dynamics: Dynamics::new(params),
        }
    }

    /// From a whole configuration (the nominal robot).
    pub fn from_config(config: &panto_model::Config) -> Robot {
        Robot::new(&config.robot, &config.control, &config.limits)
    }

    /// Torque per ampere of motor current.
    pub fn torque_per_amp(&self) -> f64 {
        self.params.gear_ratio * self.params.torque_constant_nm_per_a
    }

    /// The current the feedforward may take on each joint.
    pub fn current_allowed_a(&self) -> f64 {
        self.limits.feedforward_current_share * self.params.current_limit_a
    }

    /// The pose at `p`, refused outside the workspace or nearer a singularity than the
    /// configured margins ([`workspace_pose`]).
    pub fn pose(&self, p: Vector2<f64>) -> Result<Pose, String> {
        workspace_pose(&self.params.links, &self.control, p)
    }

    /// Joint speeds and motor currents of the nominal robot following (p, ṗ, p̈).
    pub fn effort(
        &self,
        pose: &Pose,
        v: Vector2<f64>,
        a: Vector2<f64>,
    ) -> Result<(Vector2<f64>, Vector2<f64>), String> {
        let j_inv = pose
            .jacobian_inverse(&self.params.links)
            .map_err(|e| e.to_string())?;
        let qd = j_inv * v;
        let terms = self.dynamics.evaluate_at(pose, qd);
        let qdd = j_inv * (a - terms.jdot_qdot);
        let torque = terms.mass * qdd + terms.bias + terms.gravity + self.dynamics.friction(qd);
        Ok((qd, torque / self.torque_per_amp()))
    }
}

/// The nominal robot's pose at `p`, refused outside the workspace or nearer a singularity than
/// `[control]`'s margins: the one check of a point, for paths, circles and holds alike.
pub fn workspace_pose(
    links: &Links,
    control: &ControlParams,
    p: Vector2<f64>,
) -> Result<Pose, String> {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return Err("the point is not finite".into());
    }
    // Written only for a refusal: every sample of a path comes through here.
    let at = || format!("({:.3}, {:.3}) mm", p[0] * 1e3, p[1] * 1e3);
    let pose =
        inverse_pose(links, p).map_err(|e| format!("{} is outside the workspace: {e}", at()))?;
    let (name, value) = pose.singularity().worst();
    if value < control.singularity_min_sin {
        return Err(format!(
            "{} is near a singularity: {name} = {value:.3} < {} (control.singularity_min_sin)",
            at(),
            control.singularity_min_sin
        ));
    }
    let cond = condition_number(&pose.jacobian(links));
    if cond > control.max_jacobian_condition {
        return Err(format!(
            "{} is near a singularity: cond J = {cond:.1} > {} (control.max_jacobian_condition)",
            at(),
            control.max_jacobian_condition
        ));
    }
    Ok(pose)
}

/// The largest values a timed path asks for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Peaks {
    pub speed_m_s: f64,
    pub acceleration_m_s2: f64,
    /// Tangential jerk, by differences of the samples' accelerations.
    pub jerk_m_s3: f64,
    pub joint_speed_rad_s: [f64; 2],
    pub current_a: [f64; 2],
}

/// The first sample of a path that breaks a limit.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    pub index: usize,
    pub line: u32,
    /// Which limit, as `[limits]`/`[control]` names it.
    pub limit: &'static str,
    /// By how much (value / limit; ∞ for a point outside the workspace).
    pub ratio: f64,
    pub reason: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: ", self.line)?;
        }
        write!(f, "{} (sample {})", self.reason, self.index)
    }
}

impl Robot {
    /// Checks every sample of a timed path (workspace, singularities, speed, acceleration,
    /// joint speeds, currents) and returns the peaks, or the first sample that breaks a limit.
    pub fn check(&self, period_s: f64, points: &[PathPoint]) -> Result<Peaks, Violation> {
        let l = &self.limits;
        let mut peaks = Peaks::default();
        let over = |value: f64, limit: f64| value > limit * (1.0 + SLACK);
        for (index, point) in points.iter().enumerate() {
            let fail = |limit, ratio, reason: String| Violation {
                index,
                line: point.line,
                limit,
                ratio,
                reason,
            };
            let p = Vector2::from(point.position_m);
            let v = Vector2::from(point.velocity_m_s);
            let a = Vector2::from(point.acceleration_m_s2);
            if !(v.iter().chain(a.iter()).all(|x| x.is_finite())) {
                return Err(fail("finite", f64::INFINITY, "a rate is not finite".into()));
            }
            let pose = self
                .pose(p)
                .map_err(|r| fail("workspace", f64::INFINITY, r))?;
            let (speed, accel) = (v.norm(), a.norm());
            peaks.speed_m_s = peaks.speed_m_s.max(speed);
            peaks.acceleration_m_s2 = peaks.acceleration_m_s2.max(accel);
            if over(speed, l.speed_m_s) {
                return Err(fail(
                    "limits.speed_m_s",
                    speed / l.speed_m_s,
                    format!(
                        "{:.1} mm/s at ({:.3}, {:.3}) mm is over limits.speed_m_s = {} mm/s",
                        speed * 1e3,
                        p[0] * 1e3,
                        p[1] * 1e3,
                        l.speed_m_s * 1e3
                    ),
                ));
            }
            if over(accel, l.acceleration_m_s2) {
                return Err(fail(
                    "limits.acceleration_m_s2",
                    accel / l.acceleration_m_s2,
                    format!(
                        "{accel:.3} m/s² at ({:.3}, {:.3}) mm is over limits.acceleration_m_s2 = {}",
                        p[0] * 1e3,
                        p[1] * 1e3,
                        l.acceleration_m_s2
                    ),
                ));
            }
            if index > 0 {
                let previous = Vector2::from(points[index - 1].acceleration_m_s2);
                peaks.jerk_m_s3 = peaks.jerk_m_s3.max((a - previous).norm() / period_s);
                // A sample may not jump further than its speeds carry it.
                let from = Vector2::from(points[index - 1].position_m);
                let step = (p - from).norm();
                let carried =
                    0.5 * (speed + Vector2::from(points[index - 1].velocity_m_s).norm()) * period_s
                        + l.acceleration_m_s2 * period_s * period_s;
                if step > carried * 1.01 + 1e-12 {
                    return Err(fail(
                        "limits.speed_m_s",
                        step / carried.max(f64::MIN_POSITIVE),
                        format!(
                            "the path jumps {:.3} µm in one sample at ({:.3}, {:.3}) mm, more than its speed carries it",
                            step * 1e6,
                            p[0] * 1e3,
                            p[1] * 1e3
                        ),
                    ));
                }
            }
            let (qd, current) = self
                .effort(&pose, v, a)
                .map_err(|r| fail("workspace", f64::INFINITY, r))?;
            for j in 0..2 {
                peaks.joint_speed_rad_s[j] = peaks.joint_speed_rad_s[j].max(qd[j].abs());
                peaks.current_a[j] = peaks.current_a[j].max(current[j].abs());
                if over(qd[j].abs(), l.joint_speed_rad_s) {
                    return Err(fail(
                        "limits.joint_speed_rad_s",
                        qd[j].abs() / l.joint_speed_rad_s,
                        format!(
                            "joint {} turns at {:.3} rad/s at ({:.3}, {:.3}) mm, over limits.joint_speed_rad_s = {}",
                            if j == 0 { 1 } else { 4 },
                            qd[j].abs(),
                            p[0] * 1e3,
                            p[1] * 1e3,
                            l.joint_speed_rad_s
                        ),
                    ));
                }
                let allowed = self.current_allowed_a();
                if over(current[j].abs(), allowed) {
                    return Err(fail(
                        "limits.feedforward_current_share",
                        current[j].abs() / allowed,
                        format!(
                            "joint {} needs {:.3} A at ({:.3}, {:.3}) mm, over {allowed:.3} A \
                             (limits.feedforward_current_share = {} of {} A)",
                            if j == 0 { 1 } else { 4 },
                            current[j].abs(),
                            p[0] * 1e3,
                            p[1] * 1e3,
                            l.feedforward_current_share,
                            self.params.current_limit_a
                        ),
                    ));
                }
            }
        }
        Ok(peaks)
    }
}
