//! A program of motions (contours, rapids, dwells) timed into one path the controller follows,
//! with an approach move first when the robot is elsewhere.

use nalgebra::Vector2;
use panto_protocol::PathPoint;

use crate::geometry::{contours, Move};
use crate::limits::{Peaks, Robot};
use crate::ptp::point_to_point;
use crate::timing::time_contour;
use crate::PathError;

/// Sample period of a timed path: the controller interpolates between samples.
pub const PATH_PERIOD_S: f64 = 1e-3;

/// Closer than this to the start, a path needs no approach move.
pub const APPROACH_BELOW_M: f64 = 0.1e-6;

/// One motion of a program.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Feed moves, blended at their corners where they may be (see [`contours`]).
    Feed { moves: Vec<Move>, tolerance_m: f64 },
    /// A rapid (G0): a point-to-point move, not scored as a feed move.
    Rapid { to: Vector2<f64>, line: u32 },
    /// A point-to-point move that is the motion asked for (`pantograph move`).
    Move { to: Vector2<f64>, line: u32 },
    /// At rest for a time (G4).
    Dwell { seconds: f64, line: u32 },
}

/// What a reader made of a file or a shape: its motions, where it starts, and what it noticed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Program {
    pub start: Option<Vector2<f64>>,
    pub steps: Vec<Step>,
    /// Things a user should be told once (ignored words, ...).
    pub notes: Vec<String>,
}

/// A path timed within the limits: samples every `period_s`, from rest to rest.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedPath {
    pub period_s: f64,
    pub points: Vec<PathPoint>,
    pub report: Report,
}

/// What the timing found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Report {
    pub peaks: Peaks,
    /// Total duration of the contours' time-optimal profiles (before smoothing).
    pub optimal_s: f64,
    /// What the jerk smoothing added to the contours' durations.
    pub smoothing_s: f64,
    /// Duration of the rapids and the approach.
    pub rapid_s: f64,
    pub dwell_s: f64,
    /// The most the limits had to be tightened after smoothing (1: not at all).
    pub tightened: f64,
    pub contours: usize,
    /// Feed length (m).
    pub feed_length_m: f64,
    pub notes: Vec<String>,
}

impl TimedPath {
    pub fn duration_s(&self) -> f64 {
        self.points.len().saturating_sub(1) as f64 * self.period_s
    }

    /// The sample nearest to time `t` (clamped to the path).
    pub fn point_at(&self, t: f64) -> Option<&PathPoint> {
        let last = self.points.len().checked_sub(1)?;
        let k = (t / self.period_s).round();
        let k = if k.is_nan() || k <= 0.0 {
            0
        } else {
            (k as usize).min(last)
        };
        self.points.get(k)
    }
}

impl Program {
    /// Where the program ends.
    pub fn end(&self) -> Option<Vector2<f64>> {
        self.steps.iter().rev().find_map(|step| match step {
            Step::Feed { moves, .. } => moves.last().map(|m| m.segment.end()),
            Step::Rapid { to, .. } | Step::Move { to, .. } => Some(*to),
            Step::Dwell { .. } => None,
        })
    }
}

/// Times `program` from `from` (the robot's position; an approach move goes first when it is
/// elsewhere than the program's start) and checks every sample.
pub fn time(robot: &Robot, program: &Program, from: Vector2<f64>) -> Result<TimedPath, PathError> {
    let period = PATH_PERIOD_S;
    let mut points: Vec<PathPoint> = vec![PathPoint {
        position_m: from.into(),
        ..PathPoint::default()
    }];
    let mut report = Report {
        tightened: 1.0,
        notes: program.notes.clone(),
        ..Report::default()
    };
    robot.pose(from).map_err(|reason| PathError::Point {
        line: 0,
        reason: format!("the robot's position: {reason}"),
    })?;
    let mut at = from;
    let append = |points: &mut Vec<PathPoint>, piece: Vec<PathPoint>| {
        points.extend(piece.into_iter().skip(1));
    };
    let approach = |at: Vector2<f64>, to: Vector2<f64>, line: u32| {
        point_to_point(robot, at, to, period, line, true)
    };
    if let Some(start) = program.start {
        if (start - at).norm() > APPROACH_BELOW_M {
            let piece = approach(at, start, 0)?;
            report.rapid_s += (piece.len() - 1) as f64 * period;
            append(&mut points, piece);
            at = start;
        }
    }
    for step in &program.steps {
        match step {
            Step::Feed { moves, tolerance_m } => {
                for contour in contours(moves, *tolerance_m) {
                    let start = contour.start().unwrap_or(at);
                    if (start - at).norm() > APPROACH_BELOW_M {
                        // A feed move that does not start where the last one ended: a straight
                        // move there first, from rest.
                        let piece = approach(at, start, contour.origin(0).line)?;
                        report.rapid_s += (piece.len() - 1) as f64 * period;
                        append(&mut points, piece);
                    }
                    let timed = time_contour(robot, &contour, period)?;
                    report.optimal_s += timed.optimal_s;
                    report.smoothing_s += timed.smoothing_s;
                    report.tightened = report.tightened.min(timed.tightened);
                    report.contours += 1;
                    report.feed_length_m += contour.length();
                    at = contour.end().unwrap_or(at);
                    append(&mut points, timed.points);
                }
            }
            Step::Rapid { to, line } => {
                let piece = point_to_point(robot, at, *to, period, *line, true)?;
                report.rapid_s += (piece.len() - 1) as f64 * period;
                append(&mut points, piece);
                at = *to;
            }
            Step::Move { to, line } => {
                let piece = point_to_point(robot, at, *to, period, *line, false)?;
                report.optimal_s += (piece.len() - 1) as f64 * period;
                report.feed_length_m += (*to - at).norm();
                append(&mut points, piece);
                at = *to;
            }
            Step::Dwell { seconds, line } => {
                let n = (seconds / period).round() as usize;
                report.dwell_s += n as f64 * period;
                let hold = PathPoint {
                    position_m: at.into(),
                    line: *line,
                    ..PathPoint::default()
                };
                points.extend(std::iter::repeat_n(hold, n));
            }
        }
        if points.len() > MAX_POINTS {
            return Err(PathError::Timing(format!(
                "the path lasts over {:.0} s ({MAX_POINTS} samples of {} ms): split the program",
                MAX_POINTS as f64 * period,
                period * 1e3
            )));
        }
    }
    report.peaks = robot.check(period, &points).map_err(|v| PathError::Point {
        line: v.line,
        reason: v.reason,
    })?;
    Ok(TimedPath {
        period_s: period,
        points,
        report,
    })
}

/// The longest path (samples): one hour at 1 kHz.
pub const MAX_POINTS: usize = 3_600_000;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;
    use panto_model::Config;

    #[test]
    fn every_shape_is_timed_from_rest_to_rest_within_every_limit() {
        let config = Config::default_config().unwrap();
        let robot = Robot::from_config(&config);
        let c = Vector2::new(0.015, 0.065);
        let cases = [
            shapes::square(c, 0.01, 0.2e-3),
            shapes::figure_eight(c, 0.01, 0.006),
            shapes::raster(c - Vector2::new(0.004, 0.002), 0.008, 0.5e-3, 8),
            shapes::line(c, c + Vector2::new(0.01, 0.0)),
            shapes::arc(c, c + Vector2::new(0.003, 0.0), 4.0),
            shapes::point_to_point(c + Vector2::new(0.01, 0.0)),
        ];
        for program in cases {
            let timed = time(&robot, &program, c - Vector2::new(0.001, 0.0)).unwrap();
            let (first, last) = (timed.points[0], *timed.points.last().unwrap());
            assert_eq!(first.velocity_m_s, [0.0; 2]);
            assert_eq!(last.velocity_m_s, [0.0; 2]);
            let end = program.end().unwrap();
            let miss = (Vector2::from(last.position_m) - end).norm();
            assert!(miss < 1e-12, "{miss}");
            // The timing keeps a share of the speed for the feedback; the check holds them all.
            let p = timed.report.peaks;
            assert!(p.speed_m_s <= 0.9 * robot.limits.speed_m_s * 1.01, "{p:?}");
            assert!(robot.check(timed.period_s, &timed.points).is_ok());
            // An approach from elsewhere comes first, as a rapid.
            assert_eq!(timed.points[1].rapid, program.start.is_some());
        }
    }

    #[test]
    fn a_move_is_straight_jerk_limited_and_ends_on_its_target() {
        let config = Config::default_config().unwrap();
        let robot = Robot::from_config(&config);
        let (from, to) = (Vector2::new(0.005, 0.065), Vector2::new(0.025, 0.065));
        let timed = time(&robot, &shapes::point_to_point(to), from).unwrap();
        assert!(timed
            .points
            .iter()
            .all(|p| (p.position_m[1] - 0.065).abs() < 1e-12));
        assert!(timed.points.iter().all(|p| !p.rapid));
        let p = timed.report.peaks;
        // Phase-synchronised: the jerk is the vector's, at the limit, not over it.
        assert!(p.jerk_m_s3 <= robot.limits.jerk_m_s3 * 1.001, "{p:?}");
        assert!(p.acceleration_m_s2 <= robot.limits.acceleration_m_s2 * (1.0 + 1e-9));
        // Diagonal: still straight.
        let diagonal = time(
            &robot,
            &shapes::point_to_point(to + Vector2::new(0.0, 0.004)),
            from,
        )
        .unwrap();
        for point in &diagonal.points {
            let d = Vector2::from(point.position_m) - from;
            assert!((d[1] * 0.02 - d[0] * 0.004).abs() < 1e-12, "{d:?}");
        }
    }

    #[test]
    fn refusals_name_the_point_and_the_limit() {
        let config = Config::default_config().unwrap();
        let robot = Robot::from_config(&config);
        let c = Vector2::new(0.015, 0.065);
        // Out of reach: the first sample past the singularity margin on the way is named.
        let far = time(&robot, &shapes::line(c, c + Vector2::new(0.0, 0.05)), c).unwrap_err();
        assert!(far.to_string().starts_with("(15.000, 7"), "{far}");
        assert!(far.to_string().contains("singularity_min_sin"), "{far}");
        let outside = robot.pose(Vector2::new(0.015, 0.2)).unwrap_err();
        assert!(outside.contains("outside the workspace"), "{outside}");
        // Through a singularity: up to where the legs stretch.
        let stretched = time(&robot, &shapes::line(c, Vector2::new(0.015, 0.0785)), c).unwrap_err();
        assert!(
            stretched.to_string().contains("near a singularity"),
            "{stretched}"
        );
        assert_eq!(stretched.to_string().lines().count(), 1);
    }
}
