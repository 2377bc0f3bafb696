//! The point-to-point move: rest to rest, straight in task space, jerk-limited and
//! time-optimal, by Ruckig (rsruckig) on the two axes with phase synchronisation: both axes
//! follow one profile scaled by their share of the displacement, so the end effector stays on
//! the line, and the speed, acceleration and jerk limits hold for the vector, not per axis.
//! Where a joint speed or a current would go over its limit, the move is slowed (the same
//! profile stretched in time by the ratio) until none does.

use nalgebra::Vector2;
use panto_protocol::PathPoint;
use rsruckig::prelude::*;

use crate::limits::Robot;
use crate::PathError;

/// A point-to-point move timed and sampled every `period_s`, from rest at `from` to rest at
/// `to`; each sample carries `line` and `rapid`.
pub fn point_to_point(
    robot: &Robot,
    from: Vector2<f64>,
    to: Vector2<f64>,
    period_s: f64,
    line: u32,
    rapid: bool,
) -> Result<Vec<PathPoint>, PathError> {
    let distance = (to - from).norm();
    let at = |p: Vector2<f64>| PathPoint {
        position_m: p.into(),
        line,
        rapid,
        ..PathPoint::default()
    };
    if distance.is_nan() || distance <= 1e-12 {
        return Ok(vec![at(to)]);
    }
    let l = &robot.limits;
    let mut slow = 1.0;
    let mut last = String::new();
    for _ in 0..8 {
        let points = profile(
            from,
            to,
            [
                l.speed_m_s * crate::timing::PLAN_SPEED_SHARE / slow,
                l.acceleration_m_s2 / (slow * slow),
                l.jerk_m_s3 / (slow * slow * slow),
            ],
            period_s,
            line,
            rapid,
        )?;
        match robot.check(period_s, &points) {
            Ok(_) => return Ok(points),
            Err(v) if v.ratio.is_finite() => {
                // Speeds scale with 1/k, inertial currents with 1/k².
                slow *= if v.limit == "limits.feedforward_current_share" {
                    v.ratio.sqrt()
                } else {
                    v.ratio
                } * 1.01;
                last = v.to_string();
            }
            Err(v) => {
                return Err(PathError::Point {
                    line,
                    reason: v.reason,
                })
            }
        }
    }
    Err(PathError::Timing(format!(
        "the move to ({:.3}, {:.3}) mm still breaks a limit slowed 8 times: {last}",
        to[0] * 1e3,
        to[1] * 1e3
    )))
}

fn profile(
    from: Vector2<f64>,
    to: Vector2<f64>,
    [v, a, j]: [f64; 3],
    period_s: f64,
    line: u32,
    rapid: bool,
) -> Result<Vec<PathPoint>, PathError> {
    let d = to - from;
    let share = d.abs() / d.norm();
    let mut otg = Ruckig::<2, ThrowErrorHandler>::new(None, period_s);
    let mut input = InputParameter::new(None);
    input.synchronization = Synchronization::Phase;
    for k in 0..2 {
        input.current_position[k] = from[k];
        input.target_position[k] = to[k];
        // A tiny floor keeps an axis that does not move valid for Ruckig.
        let s = share[k].max(1e-9);
        input.max_velocity[k] = v * s;
        input.max_acceleration[k] = a * s;
        input.max_jerk[k] = j * s;
    }
    let mut trajectory = Trajectory::new(None);
    otg.calculate(&input, &mut trajectory)
        .map_err(|e| PathError::Timing(format!("Ruckig refused the move: {e}")))?;
    let duration = trajectory.get_duration();
    let n = (duration / period_s).ceil() as usize;
    let mut points = Vec::with_capacity(n + 1);
    let (mut p, mut pv, mut pa) = (
        DataArrayOrVec::<f64, 2>::new(None, 0.0),
        DataArrayOrVec::<f64, 2>::new(None, 0.0),
        DataArrayOrVec::<f64, 2>::new(None, 0.0),
    );
    for k in 0..=n {
        let t = (k as f64 * period_s).min(duration);
        let mut section = None;
        trajectory.at_time(
            t,
            &mut Some(&mut p),
            &mut Some(&mut pv),
            &mut Some(&mut pa),
            &mut None,
            &mut section,
        );
        let at_end = k == n;
        points.push(PathPoint {
            position_m: if at_end { to.into() } else { [p[0], p[1]] },
            velocity_m_s: if at_end { [0.0; 2] } else { [pv[0], pv[1]] },
            acceleration_m_s2: if at_end { [0.0; 2] } else { [pa[0], pa[1]] },
            line,
            rapid,
        });
    }
    Ok(points)
}
