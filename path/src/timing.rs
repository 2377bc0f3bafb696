//! Timing a contour within the limits: TOPP-RA on the nominal model, then jerk bounded by
//! smoothing the profile, then every sample checked again.
//!
//! Constraints at each gridpoint (x = ṡ², u = s̈; p′ = dp/ds, p″ = d²p/ds²):
//! - speed: |p′|²·x ≤ v̄² and, where the program sets a feed F, |p′|²·x ≤ F²;
//! - acceleration p̈ = p′u + p″x inside the 16-gon inscribed in the circle |p̈| ≤ ā (the
//!   circle itself is not linear in (u, x); the polygon gives up at most 1.9 %);
//! - joint speeds: q′ = J⁻¹p′, q′ⱼ²·x ≤ q̇̄²;
//! - currents: τ = M q′ u + (M q″ + b(q, q′)) x + g + τ_f, |τⱼ| ≤ share·i_max·N·kt, with
//!   q″ = J⁻¹(p″ − J̇(q′)q′) and the viscous friction bounded at the speed bound.
//!
//! Jerk: the time-optimal profile switches s̈ between its bounds; its parameter s(t) is
//! averaged over a window of T = 2·max|s̈|/j̄ (a moving average of s, ṡ and s̈, exactly, from
//! the profile's piecewise-quadratic form). The averaged profile stays on the path (only the
//! parameter is smoothed), its tangential jerk is at most j̄, and it lasts T longer. A sample
//! of the averaged profile may then ask more than a limit where the limit changes within T
//! (a corner); the limits are then tightened by the ratio and the contour timed again.

use std::f64::consts::PI;

use nalgebra::Vector2;
use panto_protocol::PathPoint;

use crate::geometry::Contour;
use crate::limits::Robot;
use crate::topp::{durations, Problem};
use crate::PathError;

/// Share of the speed limits a path is timed at: the rest is the feedback's (the truth's
/// speed is the reference's plus the rate of the tracking error).
pub const PLAN_SPEED_SHARE: f64 = 0.9;

const POLYGON: usize = 16;
const ROWS: usize = POLYGON + 4;

/// Grid spacing: at most this along a line, and 5° of turn along an arc.
const LINE_STEP_M: f64 = 0.5e-3;
const ARC_STEP_RAD: f64 = 5.0 * PI / 180.0;

/// A contour's timing: the samples, and the durations before and after smoothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    pub points: Vec<PathPoint>,
    /// TOPP-RA's duration, before the jerk smoothing.
    pub optimal_s: f64,
    /// The smoothing window (the lengthening of the duration).
    pub smoothing_s: f64,
    /// How far the limits had to be tightened after smoothing (1: not at all).
    pub tightened: f64,
}

/// Scales of the limits for one timing attempt.
#[derive(Debug, Clone, Copy)]
struct Scale {
    speed: f64,
    effort: f64,
}

/// The constraint rows along the contour's grid.
pub fn problem(robot: &Robot, contour: &Contour) -> Result<Problem, PathError> {
    problem_scaled(
        robot,
        contour,
        Scale {
            speed: 1.0,
            effort: 1.0,
        },
    )
}

fn grid(contour: &Contour) -> Vec<(f64, usize)> {
    let mut grid = Vec::new();
    for (i, segment) in contour.segments().iter().enumerate() {
        let (start, length) = contour.span(i);
        let step = LINE_STEP_M.min(segment.radius() * ARC_STEP_RAD);
        // At least two intervals a segment and 16 a contour: a profile from rest to rest needs
        // gridpoints inside it.
        let share = (16.0 * length / contour.length()).ceil() as usize;
        let n = ((length / step).ceil() as usize).max(2).max(share);
        for k in 0..n {
            grid.push((start + length * k as f64 / n as f64, i));
        }
    }
    let last = contour.segments().len().saturating_sub(1);
    grid.push((contour.length(), last));
    grid
}

fn problem_scaled(robot: &Robot, contour: &Contour, scale: Scale) -> Result<Problem, PathError> {
    let l = &robot.limits;
    let speed = l.speed_m_s * PLAN_SPEED_SHARE * scale.speed;
    let joint_speed = l.joint_speed_rad_s * PLAN_SPEED_SHARE * scale.speed;
    let accel = l.acceleration_m_s2 * scale.effort * (PI / POLYGON as f64).cos();
    let torque = robot.current_allowed_a() * robot.torque_per_amp() * scale.effort;
    let r = &robot.params;
    let grid = grid(contour);
    let mut problem = Problem {
        s: Vec::with_capacity(grid.len()),
        per_point: ROWS,
        rows: Vec::with_capacity(grid.len() * ROWS),
        x_max: Vec::with_capacity(grid.len()),
    };
    let normals: Vec<Vector2<f64>> = (0..POLYGON)
        .map(|k| {
            let a = 2.0 * PI * k as f64 / POLYGON as f64;
            Vector2::new(a.cos(), a.sin())
        })
        .collect();
    for (index, &(s, mut i)) in grid.iter().enumerate() {
        // At a junction (the grid puts each segment's start on a gridpoint): the side that
        // curves more, and the slower feed of the two.
        let junction = index > 0 && i > 0 && contour.span(i).0 == s;
        let mut feed = contour.feed(i);
        if junction {
            feed = feed.min(contour.feed(i - 1));
            if contour.at_in(i - 1, s).ddp.norm() > contour.at_in(i, s).ddp.norm() {
                i -= 1;
            }
        }
        let feed = feed * scale.speed;
        let local = contour.at_in(i, s);
        let pose = robot.pose(local.p).map_err(|reason| PathError::Point {
            line: contour.origin(i).line,
            reason,
        })?;
        let j_inv = pose
            .jacobian_inverse(&r.links)
            .map_err(|e| PathError::Point {
                line: contour.origin(i).line,
                reason: e.to_string(),
            })?;
        let q1 = j_inv * local.dp;
        let terms = robot.dynamics.evaluate_at(&pose, q1);
        let q2 = j_inv * (local.ddp - terms.jdot_qdot);
        let a_coef = terms.mass * q1;
        let b_coef = terms.mass * q2 + terms.bias;
        let tangent2 = local.dp.norm_squared().max(f64::MIN_POSITIVE);
        let mut x_max = (speed * speed / tangent2).min(feed * feed / tangent2);
        for qj in q1.iter() {
            if qj.abs() > 0.0 {
                x_max = x_max.min((joint_speed / qj).powi(2));
            }
        }
        for n in &normals {
            problem
                .rows
                .push([n.dot(&local.dp), n.dot(&local.ddp), accel]);
        }
        let n = r.gear_ratio;
        for j in 0..2 {
            let friction = n * r.coulomb_friction_nm
                + r.viscous_friction_nm_s_per_rad * n * n * q1[j].abs() * x_max.sqrt();
            let room = torque - friction;
            let g = terms.gravity[j];
            problem.rows.push([a_coef[j], b_coef[j], room - g]);
            problem.rows.push([-a_coef[j], -b_coef[j], room + g]);
        }
        problem.s.push(s);
        problem.x_max.push(x_max);
    }
    Ok(problem)
}

/// s(t) of a solved grid: constant s̈ over each interval, with ∫s dt for the moving average.
struct Profile {
    t: Vec<f64>,
    s: Vec<f64>,
    sd: Vec<f64>,
    u: Vec<f64>,
    integral: Vec<f64>,
}

impl Profile {
    fn new(s: &[f64], x: &[f64]) -> Profile {
        let dt = durations(s, x);
        let n = s.len();
        let (mut t, mut integral) = (vec![0.0; n], vec![0.0; n]);
        let sd: Vec<f64> = x.iter().map(|x| x.sqrt()).collect();
        let mut u = vec![0.0; n.saturating_sub(1)];
        for i in 0..n - 1 {
            let h = dt[i];
            u[i] = if h > 0.0 {
                (sd[i + 1] - sd[i]) / h
            } else {
                0.0
            };
            t[i + 1] = t[i] + h;
            integral[i + 1] = integral[i] + s[i] * h + 0.5 * sd[i] * h * h + u[i] * h * h * h / 6.0;
        }
        Profile {
            t,
            s: s.to_vec(),
            sd,
            u,
            integral,
        }
    }

    fn duration(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }

    /// (s, ṡ, ∫s) at time t, at rest before the start and after the end.
    fn at(&self, t: f64) -> (f64, f64, f64) {
        let (end, length) = (self.duration(), self.s.last().copied().unwrap_or(0.0));
        if t <= 0.0 {
            return (self.s[0], 0.0, 0.0);
        }
        if t >= end {
            let last = self.integral.last().copied().unwrap_or(0.0);
            return (length, 0.0, last + length * (t - end));
        }
        let i = self.t.partition_point(|&ti| ti <= t).saturating_sub(1);
        let h = t - self.t[i];
        let (s, sd, u) = (self.s[i], self.sd[i], self.u[i]);
        (
            s + sd * h + 0.5 * u * h * h,
            sd + u * h,
            self.integral[i] + s * h + 0.5 * sd * h * h + u * h * h * h / 6.0,
        )
    }

    fn peak_u(&self) -> f64 {
        self.u.iter().fold(0.0, |m, u| m.max(u.abs()))
    }
}

/// Times a contour from rest to rest; samples every `period_s`.
pub fn time_contour(robot: &Robot, contour: &Contour, period_s: f64) -> Result<Timed, PathError> {
    let mut scale = Scale {
        speed: 1.0,
        effort: 1.0,
    };
    let mut last = None;
    for _ in 0..8 {
        let problem = problem_scaled(robot, contour, scale)?;
        let x = problem.solve().map_err(|e| {
            let s = problem.s[e.gridpoint];
            let i = contour.index_at(s);
            PathError::Point {
                line: contour.origin(i).line,
                reason: format!(
                    "no speed, not even rest, keeps the currents within the limit at {:.3} mm along the path",
                    s * 1e3
                ),
            }
        })?;
        let profile = Profile::new(&problem.s, &x);
        let optimal_s = profile.duration();
        let longest = crate::plan::MAX_POINTS as f64 * period_s;
        if !(optimal_s.is_finite() && optimal_s < longest) {
            // Stuck inside the contour (no finite time): name where; else it lasts too long.
            let stuck = (1..x.len() - 1).find(|&i| x[i] <= 0.0);
            let reason = match stuck.filter(|_| !optimal_s.is_finite()) {
                Some(stuck) => (
                    problem.s[stuck],
                    format!(
                        "the path cannot be followed at any speed {:.3} mm along its contour",
                        problem.s[stuck] * 1e3
                    ),
                ),
                None => (
                    0.0,
                    format!(
                        "the contour from this line lasts {optimal_s:.0} s at the limits, over the \
                         {longest:.0} s a path may: split the program"
                    ),
                ),
            };
            return Err(PathError::Point {
                line: contour.origin(contour.index_at(reason.0)).line,
                reason: reason.1,
            });
        }
        let window = (2.0 * profile.peak_u() / robot.limits.jerk_m_s3).max(0.0);
        let window = if window < period_s { 0.0 } else { window };
        let points = sample(contour, &profile, window, period_s);
        match robot.check(period_s, &points) {
            Ok(_) => {
                return Ok(Timed {
                    points,
                    optimal_s,
                    smoothing_s: window,
                    tightened: scale.speed.min(scale.effort),
                })
            }
            Err(v) if v.ratio.is_finite() => {
                let factor = 0.99 / v.ratio;
                match v.limit {
                    "limits.speed_m_s" | "limits.joint_speed_rad_s" => scale.speed *= factor,
                    _ => scale.effort *= factor,
                }
                last = Some(v);
            }
            Err(v) => {
                return Err(PathError::Point {
                    line: v.line,
                    reason: v.reason,
                })
            }
        }
    }
    let v = last.map_or_else(|| "no timing".to_string(), |v| v.to_string());
    Err(PathError::Timing(format!(
        "the smoothed timing still breaks a limit after 8 tightenings: {v}"
    )))
}

/// Samples the profile averaged over `window` every `period_s`, from rest to rest.
fn sample(contour: &Contour, profile: &Profile, window: f64, period_s: f64) -> Vec<PathPoint> {
    let half = 0.5 * window;
    let span = profile.duration() + window;
    let n = (span / period_s).ceil() as usize;
    let mut points = Vec::with_capacity(n + 1);
    for k in 0..=n {
        let t = k as f64 * period_s - half;
        let (s, sd, sdd) = if window > 0.0 {
            let (s0, sd0, i0) = profile.at(t - half);
            let (s1, sd1, i1) = profile.at(t + half);
            ((i1 - i0) / window, (s1 - s0) / window, (sd1 - sd0) / window)
        } else {
            let (s, sd, _) = profile.at(t);
            let i = profile.t.partition_point(|&ti| ti <= t).saturating_sub(1);
            let u = if t > 0.0 && t < profile.duration() {
                profile.u.get(i).copied().unwrap_or(0.0)
            } else {
                0.0
            };
            (s, sd, u)
        };
        let s = s.clamp(0.0, contour.length());
        let i = contour.index_at(s);
        let local = contour.at_in(i, s);
        let v = local.dp * sd;
        let a = local.dp * sdd + local.ddp * sd * sd;
        points.push(PathPoint {
            position_m: local.p.into(),
            velocity_m_s: v.into(),
            acceleration_m_s2: a.into(),
            line: contour.origin(i).line,
            rapid: false,
        });
    }
    points
}
