//! A timed path received in parts (`panto/<robot>/controller/path`), without the bus: the
//! parts are taken in order into one path, whose whole check runs elsewhere than the loop (the
//! node hands it to a thread); the path checked last is what a trajectory request of its
//! number starts. Memory is bounded: one path received, one being checked, one ready.

use std::sync::Arc;

use panto_model::{ControlParams, LimitParams, RobotParams};
use panto_path::{PathPoint, Report, TimedPath};
use panto_protocol::{PathPart, PathRequest, RequestError, MAX_PATH_POINTS};

/// What a part did.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// Taken; answer at once.
    Stored,
    /// The last part: check `path` off the loop ([`check`]), then hand the outcome to
    /// [`Uploads::checked`] and answer.
    Complete { upload: u64, path: TimedPath },
}

#[derive(Debug, Clone, PartialEq)]
struct Receiving {
    upload: u64,
    period_s: f64,
    total: usize,
    points: Vec<PathPoint>,
}

/// The uploads of one controller.
#[derive(Debug, Clone, Default)]
pub struct Uploads {
    receiving: Option<Receiving>,
    /// The upload whose check runs now.
    checking: Option<u64>,
    ready: Option<(u64, Arc<TimedPath>)>,
}

fn refused(field: &'static str, reason: impl Into<String>) -> RequestError {
    RequestError::new(field, reason)
}

impl Uploads {
    /// Takes one part; a refused part changes nothing (an upload out of order is ended by a
    /// new `Begin`).
    pub fn receive(&mut self, request: PathRequest) -> Result<Received, RequestError> {
        let upload = request.upload;
        match request.part {
            PathPart::Begin { period_s, points } => {
                if let Some(checking) = self.checking {
                    return Err(refused(
                        "part",
                        format!("path {checking} is being checked: wait for its answer"),
                    ));
                }
                if !(period_s.is_finite() && period_s > 0.0 && period_s <= 0.1) {
                    return Err(refused(
                        "part.period_s",
                        format!("must be in (0, 0.1] s, got {period_s}"),
                    ));
                }
                let total = points as usize;
                if total == 0 || total > MAX_PATH_POINTS {
                    return Err(refused(
                        "part.points",
                        format!("must be in 1..={MAX_PATH_POINTS}, got {total}"),
                    ));
                }
                self.receiving = Some(Receiving {
                    upload,
                    period_s,
                    total,
                    points: Vec::new(),
                });
                Ok(Received::Stored)
            }
            PathPart::Points { offset, points } => {
                let r = self.receiving_mut(upload)?;
                if offset as usize != r.points.len() {
                    return Err(refused(
                        "part.offset",
                        format!("{offset}, but {} samples were received", r.points.len()),
                    ));
                }
                if r.points.len() + points.len() > r.total {
                    return Err(refused(
                        "part.points",
                        format!(
                            "{} more samples than the {} begun",
                            r.points.len() + points.len() - r.total,
                            r.total
                        ),
                    ));
                }
                r.points.extend_from_slice(&points);
                Ok(Received::Stored)
            }
            PathPart::End => {
                let r = self.receiving_mut(upload)?;
                if r.points.len() != r.total {
                    return Err(refused(
                        "part",
                        format!("ended after {} of {} samples", r.points.len(), r.total),
                    ));
                }
                let Some(r) = self.receiving.take() else {
                    return Err(refused("upload", "no path is being received"));
                };
                self.checking = Some(upload);
                Ok(Received::Complete {
                    upload,
                    path: TimedPath {
                        period_s: r.period_s,
                        points: r.points,
                        report: Report::default(),
                    },
                })
            }
        }
    }

    fn receiving_mut(&mut self, upload: u64) -> Result<&mut Receiving, RequestError> {
        match self.receiving.as_mut() {
            Some(r) if r.upload == upload => Ok(r),
            Some(r) => Err(refused(
                "upload",
                format!("{upload}, but path {} is being received", r.upload),
            )),
            None => Err(refused("upload", format!("{upload}: no Begin received"))),
        }
    }

    /// The outcome of [`check`] on the upload [`Received::Complete`] gave: an accepted path
    /// is the one a trajectory request of its number starts (it replaces the one before).
    pub fn checked(&mut self, upload: u64, outcome: Result<Arc<TimedPath>, RequestError>) {
        if self.checking == Some(upload) {
            self.checking = None;
        }
        if let Ok(path) = outcome {
            self.ready = Some((upload, path));
        }
    }

    /// The checked path of number `upload`.
    pub fn ready(&self, upload: u64) -> Result<Arc<TimedPath>, RequestError> {
        match &self.ready {
            Some((number, path)) if *number == upload => Ok(Arc::clone(path)),
            _ if self.checking == Some(upload) => Err(refused(
                "upload",
                format!("path {upload} is still being checked"),
            )),
            _ => Err(refused(
                "upload",
                format!("no checked path {upload}: upload it first (Begin, Points, End)"),
            )),
        }
    }
}

/// The whole check of a received path, as the controller checks any path before it moves
/// ([`crate::Trajectory::validate`]), with the peaks it found in the path's report.
pub fn check(
    robot: &RobotParams,
    control: &ControlParams,
    limits: &LimitParams,
    mut path: TimedPath,
) -> Result<Arc<TimedPath>, RequestError> {
    let peaks = crate::feed::check_path(robot, control, limits, &path)
        .map_err(|e| RequestError::new(e.field, e.reason))?;
    path.report.peaks = peaks;
    Ok(Arc::new(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_model::Config;
    use panto_protocol::Header;

    fn part(upload: u64, part: PathPart) -> PathRequest {
        PathRequest {
            header: Header::new(0, 0),
            upload,
            part,
        }
    }

    fn point(x: f64) -> PathPoint {
        PathPoint {
            position_m: [x, 0.065],
            ..PathPoint::default()
        }
    }

    fn begin(n: u32) -> PathPart {
        PathPart::Begin {
            period_s: 1e-3,
            points: n,
        }
    }

    fn points(offset: u32, xs: &[f64]) -> PathPart {
        PathPart::Points {
            offset,
            points: xs.iter().map(|&x| point(x)).collect(),
        }
    }

    #[test]
    fn parts_in_order_make_one_path_and_anything_else_is_refused_naming_the_field() {
        let mut u = Uploads::default();
        fn field<T: std::fmt::Debug>(r: Result<T, RequestError>) -> &'static str {
            r.unwrap_err().field
        }
        assert_eq!(field(u.receive(part(1, points(0, &[0.0])))), "upload");
        assert_eq!(field(u.receive(part(1, PathPart::End))), "upload");
        assert_eq!(field(u.receive(part(1, begin(0)))), "part.points");
        assert_eq!(
            field(u.receive(part(1, begin(MAX_PATH_POINTS as u32 + 1)))),
            "part.points"
        );
        for period_s in [0.0, -1e-3, f64::NAN, f64::INFINITY, 0.2] {
            let r = u.receive(part(
                1,
                PathPart::Begin {
                    period_s,
                    points: 3,
                },
            ));
            assert_eq!(field(r), "part.period_s");
        }
        assert_eq!(u.receive(part(1, begin(3))), Ok(Received::Stored));
        // Another upload's parts, a gap, too many, an early end.
        assert_eq!(field(u.receive(part(2, points(0, &[0.0])))), "upload");
        assert_eq!(field(u.receive(part(1, points(1, &[0.0])))), "part.offset");
        assert_eq!(
            field(u.receive(part(1, points(0, &[0.0; 4])))),
            "part.points"
        );
        assert_eq!(
            u.receive(part(1, points(0, &[0.01, 0.011]))),
            Ok(Received::Stored)
        );
        assert_eq!(field(u.receive(part(1, PathPart::End))), "part");
        assert_eq!(
            u.receive(part(1, points(2, &[0.012]))),
            Ok(Received::Stored)
        );
        let Ok(Received::Complete { upload, path }) = u.receive(part(1, PathPart::End)) else {
            panic!("not complete");
        };
        assert_eq!(upload, 1);
        let xs: Vec<f64> = path.points.iter().map(|p| p.position_m[0]).collect();
        assert_eq!(xs, [0.01, 0.011, 0.012]);
        assert_eq!(path.period_s, 1e-3);
        // While it is checked: not startable yet, and no new upload begins.
        assert_eq!(field(u.ready(1)), "upload");
        assert!(u
            .ready(1)
            .unwrap_err()
            .reason
            .contains("still being checked"));
        assert_eq!(field(u.receive(part(2, begin(1)))), "part");
        u.checked(1, Ok(Arc::new(path)));
        assert_eq!(u.ready(1).map(|p| p.points.len()), Ok(3));
        assert_eq!(field(u.ready(2)), "upload");
        // A refused check keeps the path checked before.
        assert_eq!(u.receive(part(2, begin(1))), Ok(Received::Stored));
        assert_eq!(u.receive(part(2, points(0, &[0.0]))), Ok(Received::Stored));
        assert!(matches!(
            u.receive(part(2, PathPart::End)),
            Ok(Received::Complete { upload: 2, .. })
        ));
        u.checked(2, Err(RequestError::new("points", "no")));
        assert!(u.ready(1).is_ok());
        assert_eq!(field(u.ready(2)), "upload");
    }

    #[test]
    fn the_check_refuses_a_path_the_controller_would_refuse_and_reports_the_peaks() {
        let config = Config::default_config().unwrap();
        let (robot, control, limits) = (config.robot, config.control, config.limits);
        let timed = panto_path::time(
            &panto_path::Robot::from_config(&config),
            &panto_path::shapes::point_to_point(nalgebra::Vector2::new(0.017, 0.065)),
            nalgebra::Vector2::new(0.015, 0.065),
        )
        .unwrap();
        let mut received = timed.clone();
        received.report = Report::default();
        let checked = check(&robot, &control, &limits, received.clone()).unwrap();
        assert_eq!(checked.points, timed.points);
        assert!(checked.report.peaks.speed_m_s > 0.0);
        assert!(checked.report.peaks.speed_m_s <= limits.speed_m_s);
        // One sample out of the workspace: refused, naming the points and the sample.
        let mut bad = received.clone();
        let k = bad.points.len() / 2;
        bad.points[k].position_m = [0.5, 0.5];
        let refused = check(&robot, &control, &limits, bad).unwrap_err();
        assert_eq!(refused.field, "points", "{refused}");
        // Not at rest at its end.
        let mut moving = received;
        if let Some(last) = moving.points.last_mut() {
            last.velocity_m_s = [1e-3, 0.0];
        }
        assert_eq!(
            check(&robot, &control, &limits, moving).unwrap_err().field,
            "points"
        );
    }
}
