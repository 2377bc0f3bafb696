//! What a recording adds to the streams, without I/O: the controller's reference at each truth
//! sample (from its trajectory events) and the true position's error against it, in µm, on the
//! channels `panto/<robot>/view/reference` and `panto/<robot>/view/error`. The live view sends
//! the same channels, thinned, so that one layout opens a recording and a live run.

use std::sync::Arc;

use panto_controller::{FeedClock, Trajectory};
use panto_path::{PathPoint, Report, TimedPath};
use panto_protocol::{
    ControllerChange, ControllerEvent, Header, TrajectoryCommand, Truth, MAX_PATH_POINTS,
};
use schemars::JsonSchema;
use serde::Serialize;

pub use crate::schema::schema_of;

/// The derived JSON channels: the name under `panto/<robot>/view/`, the schema's name and the
/// JSON Schema.
pub fn derived_channels() -> [(&'static str, &'static str, Vec<u8>); 2] {
    [
        (
            "error",
            "panto.view.TrackingError",
            schema_of::<TrackingError>(),
        ),
        (
            "reference",
            "panto.view.ReferencePoint",
            schema_of::<ReferencePoint>(),
        ),
    ]
}

/// The position error against the reference (channel `panto/<robot>/view/error`), and both
/// positions about the trajectory's centre, the paper's Fig. 8/9 view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct TrackingError {
    /// The truth sample's header.
    pub header: Header,
    /// True end-effector position minus the reference, x and y, in µm.
    pub error_um: [f64; 2],
    /// Its length in µm.
    pub norm_um: f64,
    /// The true position about the circle's centre (the hold point), in µm.
    pub position_um: [f64; 2],
    /// The reference about the same centre, in µm.
    pub reference_um: [f64; 2],
}

/// The controller's reference at a step (channel `panto/<robot>/view/reference`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct ReferencePoint {
    pub header: Header,
    pub position_m: [f64; 2],
}

/// A truth sample with the reference at its step and the trajectory's centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    pub truth: Truth,
    pub reference_m: [f64; 2],
    pub center_m: [f64; 2],
}

impl Tracked {
    /// The error's length in m (what the live view thins on).
    pub fn error_norm_m(&self) -> f64 {
        norm(sub(self.truth.position_m, self.reference_m))
    }

    /// The two derived messages of this sample.
    pub fn messages(&self) -> (TrackingError, ReferencePoint) {
        let um_about = |p: [f64; 2], c: [f64; 2]| {
            let d = sub(p, c);
            [d[0] * 1e6, d[1] * 1e6]
        };
        let error_um = um_about(self.truth.position_m, self.reference_m);
        let header = self.truth.header;
        (
            TrackingError {
                header,
                error_um,
                norm_um: norm(error_um),
                position_um: um_about(self.truth.position_m, self.center_m),
                reference_um: um_about(self.reference_m, self.center_m),
            },
            ReferencePoint {
                header,
                position_m: self.reference_m,
            },
        )
    }
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// The trajectory the controller follows, from its events.
#[derive(Debug, Clone)]
struct Following {
    epoch: u32,
    start_seq: u64,
    trajectory: Trajectory,
    center_m: [f64; 2],
    /// A path's feed after a pause, resume or override.
    feed: Option<FeedClock>,
}

/// The paths a controller announced (`PathSamples` events), assembled: the one being received
/// and the last complete one. Parts out of order or over the protocol's bound are dropped.
#[derive(Debug, Clone, Default)]
pub struct RecordedPaths {
    receiving: Option<(u64, f64, usize, Vec<PathPoint>)>,
    complete: Option<(u64, Arc<TimedPath>)>,
}

impl RecordedPaths {
    /// Takes a `PathSamples` change (any other is ignored).
    pub fn take(&mut self, change: &ControllerChange) {
        let ControllerChange::PathSamples {
            upload,
            period_s,
            total,
            offset,
            points,
        } = change
        else {
            return;
        };
        let total = *total as usize;
        if *offset == 0 {
            self.receiving = (total <= MAX_PATH_POINTS).then(|| {
                (
                    *upload,
                    *period_s,
                    total,
                    Vec::with_capacity(total.min(1 << 16)),
                )
            });
        }
        let Some((number, period, want, received)) = self.receiving.as_mut() else {
            return;
        };
        if *number != *upload
            || *offset as usize != received.len()
            || received.len() + points.len() > *want
        {
            self.receiving = None;
            return;
        }
        received.extend_from_slice(points);
        if received.len() == *want {
            let path = TimedPath {
                period_s: *period,
                points: std::mem::take(received),
                report: Report::default(),
            };
            self.complete = Some((*upload, Arc::new(path)));
            self.receiving = None;
        }
    }

    /// The complete path `upload`, if its samples were all recorded.
    pub fn path(&self, upload: u64) -> Option<Arc<TimedPath>> {
        self.complete
            .as_ref()
            .filter(|(number, _)| *number == upload)
            .map(|(_, path)| Arc::clone(path))
    }
}

/// The controller's reference, followed from its events: the control period from its start
/// (`Fresh`), the trajectory and the step it began at from each accepted trajectory. A reset
/// (a fresh controller, another run) forgets the trajectory.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    period_s: Option<f64>,
    following: Option<Following>,
    paths: RecordedPaths,
}

impl Tracker {
    /// A tracker of a controller stepping every `period_s` (None: unknown until its start
    /// event).
    pub fn new(period_s: Option<f64>) -> Tracker {
        Tracker {
            period_s,
            following: None,
            paths: RecordedPaths::default(),
        }
    }

    /// One of the controller's events.
    pub fn event(&mut self, m: &ControllerEvent) {
        match &m.change {
            ControllerChange::Fresh { rate_hz, .. } => {
                if rate_hz.is_finite() && *rate_hz > 0.0 {
                    self.period_s = Some(1.0 / rate_hz);
                }
                self.following = None;
            }
            ControllerChange::PathSamples { .. } => self.paths.take(&m.change),
            ControllerChange::Feed(state) => {
                if let Some(f) = self.following.as_mut() {
                    f.feed = Some((*state).into());
                }
            }
            // Feed requests are announced as `Feed`, with the clock they made.
            ControllerChange::Trajectory(
                TrajectoryCommand::Pause
                | TrajectoryCommand::Resume
                | TrajectoryCommand::FeedOverride { .. },
            ) => {}
            ControllerChange::Trajectory(command) => {
                let trajectory = match *command {
                    TrajectoryCommand::Circle(c) => Some(Trajectory::Circle(c.into())),
                    TrajectoryCommand::Hold { position_m } => Some(Trajectory::Hold { position_m }),
                    // A path whose samples are not all recorded gives no reference.
                    TrajectoryCommand::Path { upload } => {
                        self.paths.path(upload).map(Trajectory::Path)
                    }
                    _ => None,
                };
                self.following = trajectory.map(|trajectory| Following {
                    epoch: m.header.epoch,
                    start_seq: m.header.seq,
                    center_m: match &trajectory {
                        Trajectory::Circle(c) => c.center_m,
                        Trajectory::Hold { position_m } => *position_m,
                        Trajectory::Path(_) => trajectory.start_m(),
                    },
                    trajectory,
                    feed: None,
                });
            }
            ControllerChange::Config(_) => {}
        }
    }

    /// The reference at the step of `header` and the trajectory's centre, when the controller
    /// follows a trajectory of that run.
    fn reference_and_center(&self, header: &Header) -> Option<([f64; 2], [f64; 2])> {
        let f = self
            .following
            .as_ref()
            .filter(|f| f.epoch == header.epoch)?;
        let k = header.seq.checked_sub(f.start_seq)?;
        let t = k as f64 * self.period_s?;
        let reference = match (&f.feed, &f.trajectory) {
            (Some(clock), Trajectory::Path(path)) => clock.reference(path, t).position_m,
            _ => f.trajectory.sample(t).position_m,
        }
        .into();
        Some((reference, f.center_m))
    }

    /// Along a path at the step of `header`: its sample at the path's own time there (what
    /// that time executes: its line, whether a rapid) and whether the path has ended.
    pub fn along_path(&self, header: &Header) -> Option<(PathPoint, bool)> {
        let f = self
            .following
            .as_ref()
            .filter(|f| f.epoch == header.epoch)?;
        let Trajectory::Path(path) = &f.trajectory else {
            return None;
        };
        let t = header.seq.checked_sub(f.start_seq)? as f64 * self.period_s?;
        let tau = f.feed.map_or(t, |clock| clock.at(t).0);
        Some((*path.point_at(tau)?, tau > path.duration_s()))
    }

    /// The reference at the step of `header`, if the controller follows one there.
    pub fn reference(&self, header: &Header) -> Option<[f64; 2]> {
        self.reference_and_center(header).map(|(r, _)| r)
    }

    /// `truth` with the reference at its step, if the controller follows one there.
    pub fn track(&self, truth: &Truth) -> Option<Tracked> {
        self.reference_and_center(&truth.header)
            .map(|(reference_m, center_m)| Tracked {
                truth: *truth,
                reference_m,
                center_m,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::{CircleParams, Measurement};

    fn header(seq: u64) -> Header {
        // 10 kHz: 100 µs per step.
        Header::new(seq, seq * 100_000)
    }

    fn truth(seq: u64) -> Truth {
        Truth {
            header: header(seq),
            q_rad: [1.2, 1.9],
            qd_rad_s: [0.0; 2],
            position_m: [0.015, 0.065],
            torque_nm: [0.0; 2],
        }
    }

    fn circle_params() -> CircleParams {
        CircleParams {
            center_m: [0.015, 0.065],
            radius_m: 50e-6,
            period_s: 2.0,
            turns: 1.0,
            ramp_s: 0.0,
        }
    }

    #[test]
    fn the_error_is_against_the_reference_from_the_circles_start_until_a_reset() {
        let mut tracker = Tracker::new(Some(1e-4));
        // Before any trajectory: no reference.
        assert_eq!(tracker.track(&truth(0)), None);
        tracker.event(&ControllerEvent {
            header: header(10),
            change: ControllerChange::Trajectory(TrajectoryCommand::Circle(circle_params())),
        });
        // At the circle's start (no ramp) the reference is the circle's first point.
        let expected = Trajectory::Circle(panto_controller::Circle::from(circle_params()))
            .sample(0.0)
            .position_m;
        let mut at_start = truth(10);
        at_start.position_m = [expected[0] + 3e-6, expected[1] - 4e-6];
        let tracked = tracker.track(&at_start).expect("tracked");
        let (error, reference) = tracked.messages();
        assert!((error.error_um[0] - 3.0).abs() < 1e-6, "{error:?}");
        assert!((error.error_um[1] + 4.0).abs() < 1e-6, "{error:?}");
        assert!((error.norm_um - 5.0).abs() < 1e-6, "{error:?}");
        assert!((tracked.error_norm_m() - 5e-6).abs() < 1e-12);
        assert_eq!(reference.position_m, <[f64; 2]>::from(expected));
        // Before the circle's start step: none.
        assert_eq!(tracker.track(&truth(9)), None);
        // A reset (another run, a fresh controller) forgets the circle.
        tracker.event(&ControllerEvent {
            header: header(0).in_epoch(1),
            change: ControllerChange::Fresh {
                measurement: Measurement::Task,
                dob: true,
                kp_per_s2: 1.0,
                kv_per_s: 1.0,
                rate_hz: 1000.0,
                estimate_delay_steps: 1,
                lockstep: true,
                config_toml: String::new(),
            },
        });
        let mut next_run = truth(20);
        next_run.header = next_run.header.in_epoch(1);
        assert_eq!(tracker.track(&next_run), None);
    }
}
