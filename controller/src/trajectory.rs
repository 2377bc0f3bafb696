//! Reference trajectories in task space and their validation against the nominal workspace.
//!
//! A path (any timed path of `panto_path`: a move, a line, a contour, a G-code program) is
//! followed sample by sample, interpolated between samples by the quintic through both ends'
//! position, velocity and acceleration (continuous to the acceleration).
//!
//! A circle starts at rest at `center + radius·(1, 0)`, ramps its angular speed up with a
//! smoothstep profile over `ramp_s` (continuous acceleration), cruises, ramps down the same way
//! and ends at rest after `turns` full turns of phase.

use std::f64::consts::TAU;
use std::sync::Arc;

use nalgebra::Vector2;
use panto_model::dynamics::{evaluate, friction};
use panto_model::kinematics::{e, inverse, CarriedUnit};
use panto_model::{ControlParams, LimitParams, Links, RobotParams};
use panto_path::TimedPath;

use crate::feed;
use serde::{Deserialize, Serialize};

/// Desired end-effector motion at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub position_m: Vector2<f64>,
    pub velocity_m_s: Vector2<f64>,
    pub acceleration_m_s2: Vector2<f64>,
}

/// A circle in the plane of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Circle {
    pub center_m: [f64; 2],
    pub radius_m: f64,
    /// Time of one turn at cruise speed.
    pub period_s: f64,
    pub turns: f64,
    /// Smooth speed ramp at start and end (0: start at full speed).
    pub ramp_s: f64,
}

/// A trajectory the controller can be asked to follow.
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    Circle(Circle),
    /// Hold the end effector at a point.
    Hold {
        position_m: [f64; 2],
    },
    /// A timed path, from rest to rest.
    Path(Arc<TimedPath>),
}

/// Why a trajectory is refused, naming the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct TrajectoryError {
    pub field: &'static str,
    pub reason: String,
}

pub(crate) fn refuse(field: &'static str, reason: impl Into<String>) -> TrajectoryError {
    TrajectoryError {
        field,
        reason: reason.into(),
    }
}

impl From<panto_protocol::CircleParams> for Circle {
    fn from(c: panto_protocol::CircleParams) -> Self {
        Circle {
            center_m: c.center_m,
            radius_m: c.radius_m,
            period_s: c.period_s,
            turns: c.turns,
            ramp_s: c.ramp_s,
        }
    }
}

impl From<Circle> for panto_protocol::CircleParams {
    fn from(c: Circle) -> Self {
        panto_protocol::CircleParams {
            center_m: c.center_m,
            radius_m: c.radius_m,
            period_s: c.period_s,
            turns: c.turns,
            ramp_s: c.ramp_s,
        }
    }
}

impl Circle {
    fn omega(&self) -> f64 {
        TAU / self.period_s
    }

    /// Total duration including both ramps.
    pub fn duration_s(&self) -> f64 {
        let cruise = (TAU * self.turns - self.omega() * self.ramp_s) / self.omega();
        2.0 * self.ramp_s + cruise
    }

    /// Phase φ, φ̇, φ̈ at time t after the start.
    fn phase(&self, t: f64) -> (f64, f64, f64) {
        let w = self.omega();
        let tr = self.ramp_s;
        let total = TAU * self.turns;
        let end = self.duration_s();
        // Smoothstep s(u) = 3u² − 2u³, its integral u³ − u⁴/2 and derivative 6u(1 − u).
        let ramp = |u: f64| {
            (
                tr * (u.powi(3) - 0.5 * u.powi(4)),
                3.0 * u * u - 2.0 * u.powi(3),
                6.0 * u * (1.0 - u),
            )
        };
        if t <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if t < tr {
            let (int, s, ds) = ramp(t / tr);
            (w * int, w * s, w * ds / tr)
        } else if t < end - tr {
            (0.5 * w * tr + w * (t - tr), w, 0.0)
        } else if t < end {
            let (int, s, ds) = ramp((end - t) / tr);
            (total - w * int, w * s, -w * ds / tr)
        } else {
            (total, 0.0, 0.0)
        }
    }

    pub fn sample(&self, t: f64) -> Reference {
        let (phi, phid, phidd) = self.phase(t);
        self.reference(e(phi), phid, phidd)
    }

    /// As [`Self::sample`], the unit vector of the phase carried by `carried` from the last
    /// call's (equal to rounding, no `sin_cos` at most steps).
    #[inline]
    pub fn sample_carried(&self, t: f64, carried: &mut CarriedUnit) -> Reference {
        let (phi, phid, phidd) = self.phase(t);
        self.reference(carried.at(phi), phid, phidd)
    }

    /// The reference at phase rate `phid` and acceleration `phidd`, `radial` = e(φ).
    #[inline]
    fn reference(&self, radial: Vector2<f64>, phid: f64, phidd: f64) -> Reference {
        let r = self.radius_m;
        let tangent = Vector2::new(-radial[1], radial[0]);
        Reference {
            position_m: Vector2::from(self.center_m) + r * radial,
            velocity_m_s: r * phid * tangent,
            acceleration_m_s2: r * phidd * tangent - r * phid * phid * radial,
        }
    }

    fn check_fields(&self) -> Result<(), TrajectoryError> {
        if !self.center_m.iter().all(|c| c.is_finite()) {
            return Err(refuse("center_m", "must be finite"));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(refuse(
                "radius_m",
                format!("must be a finite length > 0, got {}", self.radius_m),
            ));
        }
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return Err(refuse(
                "period_s",
                format!("must be a finite time > 0, got {}", self.period_s),
            ));
        }
        if !(self.turns.is_finite() && self.turns > 0.0 && self.turns <= 1.0e6) {
            return Err(refuse(
                "turns",
                format!("must be in (0, 1e6], got {}", self.turns),
            ));
        }
        if !(self.ramp_s.is_finite() && self.ramp_s >= 0.0) {
            return Err(refuse(
                "ramp_s",
                format!("must be a finite time >= 0, got {}", self.ramp_s),
            ));
        }
        if self.ramp_s > self.turns * self.period_s {
            return Err(refuse(
                "ramp_s",
                format!(
                    "ramps of {} s do not fit in {} turns of {} s",
                    self.ramp_s, self.turns, self.period_s
                ),
            ));
        }
        Ok(())
    }
}

/// Checks that the point is reachable by the nominal robot and far enough from singularities
/// (the same check as every sample of a path: [`panto_path::limits::workspace_pose`]).
pub fn check_point(links: &Links, control: &ControlParams, p: Vector2<f64>) -> Result<(), String> {
    panto_path::limits::workspace_pose(links, control, p).map(|_| ())
}

impl Circle {
    /// The largest motor current the nominal robot needs to follow the circle (inverse
    /// dynamics M q̈ + b + g + friction along the reference, through the first ramp and one
    /// cruising turn), with the joint that needs it.
    pub fn peak_current_a(&self, robot: &RobotParams) -> Result<(f64, usize), String> {
        let duration = self.duration_s();
        let span = (self.ramp_s + self.period_s).min(duration);
        let n = 720;
        // Joint rates by central differences of the inverse kinematics, inside [0, duration]
        // however short the circle (found by the property test: a clamp with crossed bounds
        // panicked on a circle shorter than two steps h).
        let h = (1e-4 * self.period_s.min(1.0)).min(duration / 4.0);
        if !(h.is_finite() && h > 0.0) {
            return Err(format!("no rates over a circle of {duration} s"));
        }
        let per_amp = robot.gear_ratio * robot.torque_constant_nm_per_a;
        let joints = |t: f64| inverse(&robot.links, self.sample(t).position_m);
        let mut peak = (0.0, 0);
        for i in 0..=n {
            let t = (span * f64::from(i) / f64::from(n))
                .max(h)
                .min(duration - h);
            let (qm, q, qp) = (
                joints(t - h).map_err(|e| e.to_string())?,
                joints(t).map_err(|e| e.to_string())?,
                joints(t + h).map_err(|e| e.to_string())?,
            );
            let qd = (qp - qm) / (2.0 * h);
            let qdd = (qp - 2.0 * q + qm) / (h * h);
            let terms = evaluate(robot, q, qd).map_err(|e| e.to_string())?;
            let torque = terms.mass * qdd + terms.bias + terms.gravity + friction(robot, qd);
            for (j, tau) in torque.iter().enumerate() {
                let current = (tau / per_amp).abs();
                if !current.is_finite() {
                    return Err(format!("no finite current at t = {t:.3} s"));
                }
                if current > peak.0 {
                    peak = (current, j);
                }
            }
        }
        Ok(peak)
    }
}

impl Trajectory {
    /// Refuses a trajectory that is non-finite, leaves the nominal workspace, comes closer to
    /// a singularity than the configured margin, or needs more than
    /// `limits.feedforward_current_share` of the amplifier's limit (a path: breaks any of the
    /// `[limits]` at any sample), before anything moves.
    pub fn validate(
        &self,
        robot: &RobotParams,
        control: &ControlParams,
        limits: &LimitParams,
    ) -> Result<(), TrajectoryError> {
        let links = &robot.links;
        match self {
            Trajectory::Hold { position_m } => {
                if !position_m.iter().all(|v| v.is_finite()) {
                    return Err(refuse("position_m", "must be finite"));
                }
                check_point(links, control, Vector2::from(*position_m))
                    .map_err(|r| refuse("position_m", r))
            }
            Trajectory::Circle(c) => {
                c.check_fields()?;
                check_point(links, control, Vector2::from(c.center_m))
                    .map_err(|r| refuse("center_m", r))?;
                // The whole circle, finely enough that a 1 mm circle is sampled every 9 µm.
                let n = 360;
                for i in 0..n {
                    let a = TAU * f64::from(i) / f64::from(n);
                    let p = Vector2::from(c.center_m) + c.radius_m * Vector2::new(a.cos(), a.sin());
                    check_point(links, control, p).map_err(|r| refuse("radius_m", r))?;
                }
                let (current, joint) =
                    c.peak_current_a(robot).map_err(|r| refuse("radius_m", r))?;
                let share = limits.feedforward_current_share;
                let allowed = share * robot.current_limit_a;
                if current > allowed {
                    return Err(refuse(
                        "period_s",
                        format!(
                            "the circle needs {current:.2} A on joint {} at {} s per turn, over \
                             {allowed:.2} A ({:.0} % of the {} A amplifier limit): give a longer \
                             period_s or a smaller radius_m",
                            if joint == 0 { 1 } else { 4 },
                            c.period_s,
                            share * 100.0,
                            robot.current_limit_a
                        ),
                    ));
                }
                Ok(())
            }
            Trajectory::Path(path) => feed::check_path(robot, control, limits, path).map(|_| ()),
        }
    }

    /// Reference at time t after the trajectory started.
    pub fn sample(&self, t: f64) -> Reference {
        self.sample_carried(t, &mut CarriedUnit::default())
    }

    /// As [`Self::sample`], a circle's phase carried by `carried` from the last call
    /// ([`Circle::sample_carried`]): for a loop that samples one trajectory step by step.
    #[inline]
    pub fn sample_carried(&self, t: f64, carried: &mut CarriedUnit) -> Reference {
        match self {
            Trajectory::Circle(c) => c.sample_carried(t, carried),
            Trajectory::Hold { position_m } => Reference {
                position_m: Vector2::from(*position_m),
                velocity_m_s: Vector2::zeros(),
                acceleration_m_s2: Vector2::zeros(),
            },
            Trajectory::Path(path) => feed::path_sample(path, t),
        }
    }

    /// Duration of the motion (zero for a hold).
    pub fn duration_s(&self) -> f64 {
        match self {
            Trajectory::Circle(c) => c.duration_s(),
            Trajectory::Hold { .. } => 0.0,
            Trajectory::Path(path) => path.duration_s(),
        }
    }

    /// Where the trajectory starts.
    pub fn start_m(&self) -> [f64; 2] {
        self.sample(0.0).position_m.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_model::Config;

    fn circle() -> Circle {
        Circle {
            center_m: [0.015, 0.065],
            radius_m: 50e-6,
            period_s: 2.0,
            turns: 3.0,
            ramp_s: 0.5,
        }
    }

    #[test]
    fn starts_and_ends_at_rest_on_the_circle() {
        let c = circle();
        assert!((c.duration_s() - 6.5).abs() < 1e-12);
        let start = c.sample(0.0);
        assert!((start.position_m - Vector2::new(0.015 + 50e-6, 0.065)).norm() < 1e-15);
        assert_eq!(start.velocity_m_s, Vector2::zeros());
        let end = c.sample(c.duration_s() + 1.0);
        assert!((end.position_m - start.position_m).norm() < 1e-12);
        assert_eq!(end.velocity_m_s, Vector2::zeros());
    }

    #[test]
    fn velocity_and_acceleration_are_derivatives_and_continuous() {
        let c = circle();
        let h = 1e-6;
        for &t in &[0.1, 0.499, 0.5, 0.501, 1.3, 5.9, 6.2] {
            let r = c.sample(t);
            let fd_v = (c.sample(t + h).position_m - c.sample(t - h).position_m) / (2.0 * h);
            let fd_a = (c.sample(t + h).velocity_m_s - c.sample(t - h).velocity_m_s) / (2.0 * h);
            assert!((fd_v - r.velocity_m_s).norm() < 1e-9, "t={t} v");
            assert!((fd_a - r.acceleration_m_s2).norm() < 1e-7, "t={t} a");
            assert!((r.position_m - Vector2::from(c.center_m)).norm() - 50e-6 < 1e-12);
        }
        // Cruise speed.
        let v = c.sample(2.0).velocity_m_s.norm();
        assert!((v - TAU * 50e-6 / 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_paper_circles_need_little_current_and_fast_ones_are_refused() {
        let cfg = Config::default_config().unwrap();
        let (slow, _) = circle().peak_current_a(&cfg.robot).unwrap();
        let big = Circle {
            radius_m: 0.01,
            ..circle()
        };
        let (moderate, _) = big.peak_current_a(&cfg.robot).unwrap();
        let fast = Circle {
            period_s: 0.2,
            ramp_s: 0.1,
            ..big
        };
        let (faster, _) = fast.peak_current_a(&cfg.robot).unwrap();
        assert!(
            slow < moderate && moderate < faster,
            "{slow} {moderate} {faster}"
        );
        let limit = cfg.limits.feedforward_current_share * cfg.robot.current_limit_a;
        assert!(moderate < limit, "{moderate} A for a 10 mm circle in 2 s");
        // Shorter than two difference steps: an answer, not a panic.
        let blink = Circle {
            period_s: 1e-9,
            turns: 1e-3,
            ramp_s: 0.0,
            ..circle()
        };
        assert!(blink.peak_current_a(&cfg.robot).is_ok_and(|(i, _)| i > 1e3));
        // Ten times faster needs about a hundred times the acceleration.
        assert!(
            faster > 20.0 * moderate,
            "inertial current scales with speed²: {moderate} → {faster}"
        );
    }

    #[test]
    fn validation_names_the_field() {
        let cfg = Config::default_config().unwrap();
        let (l, ctl, lim) = (&cfg.robot, &cfg.control, &cfg.limits);
        assert!(Trajectory::Circle(circle()).validate(l, ctl, lim).is_ok());
        let cases: [(Circle, &str); 9] = [
            (
                Circle {
                    radius_m: f64::NAN,
                    ..circle()
                },
                "radius_m",
            ),
            (
                Circle {
                    radius_m: -1e-4,
                    ..circle()
                },
                "radius_m",
            ),
            (
                Circle {
                    period_s: 0.0,
                    ..circle()
                },
                "period_s",
            ),
            (
                Circle {
                    center_m: [0.015, 0.2],
                    ..circle()
                },
                "center_m",
            ),
            (
                Circle {
                    center_m: [f64::INFINITY, 0.06],
                    ..circle()
                },
                "center_m",
            ),
            // Near the top of the workspace the legs stretch.
            (
                Circle {
                    center_m: [0.015, 0.0775],
                    radius_m: 1e-3,
                    ..circle()
                },
                "radius_m",
            ),
            (
                Circle {
                    ramp_s: 10.0,
                    ..circle()
                },
                "ramp_s",
            ),
            // A 10 mm circle in 20 ms would need hundreds of amperes.
            (
                Circle {
                    radius_m: 0.01,
                    period_s: 0.02,
                    ramp_s: 0.01,
                    ..circle()
                },
                "period_s",
            ),
            (
                Circle {
                    turns: f64::NAN,
                    ..circle()
                },
                "turns",
            ),
        ];
        for (c, field) in cases {
            let err = Trajectory::Circle(c).validate(l, ctl, lim).unwrap_err();
            assert_eq!(err.field, field, "{c:?}: {err}");
        }
        let hold = Trajectory::Hold {
            position_m: [0.0, 0.0],
        };
        assert_eq!(hold.validate(l, ctl, lim).unwrap_err().field, "position_m");
    }
}
