//! A timed path followed: the reference between its samples (the quintic through both ends'
//! position, velocity and acceleration), the whole check before it moves, and the feed: the
//! rate at which the path's own time runs, which a pause, a resume or an override ramps
//! smoothly (quintic in time) to a new value, only when every sample of the ramp keeps every
//! limit.
//!
//! Along a path of time τ(t) at rate ρ = τ̇, the reference is p = P(τ), ṗ = P′(τ)·ρ and
//! p̈ = P″(τ)·ρ² + P′(τ)·ρ̇, where P′ and P″ are the path's own velocity and acceleration: at
//! ρ ≤ 1 the speed only falls, and the ramp's ρ̇ is what must fit the limits.

use nalgebra::Vector2;
use panto_model::{ControlParams, LimitParams, RobotParams};
use panto_path::{PathPoint, Peaks, TimedPath};

use panto_model::sensors::psd_position;
use panto_protocol::{MotionState, Sensors};

use crate::trajectory::{refuse, Reference, TrajectoryError};
use crate::{Controller, Trajectory};

/// A path must start and end at rest and keep every limit at every sample; what it asks at
/// most.
pub(crate) fn check_path(
    robot: &RobotParams,
    control: &ControlParams,
    limits: &LimitParams,
    path: &TimedPath,
) -> Result<Peaks, TrajectoryError> {
    if !(path.period_s.is_finite() && path.period_s > 0.0 && path.period_s <= 0.1) {
        return Err(refuse(
            "period_s",
            format!("must be in (0, 0.1] s, got {}", path.period_s),
        ));
    }
    let at_rest = |p: &PathPoint| p.velocity_m_s == [0.0; 2] && p.acceleration_m_s2 == [0.0; 2];
    match (path.points.first(), path.points.last()) {
        (Some(first), Some(last)) if at_rest(first) && at_rest(last) => {}
        (Some(_), Some(_)) => return Err(refuse("points", "a path starts and ends at rest")),
        _ => return Err(refuse("points", "a path has at least one point")),
    }
    panto_path::Robot::new(robot, control, limits)
        .check(path.period_s, &path.points)
        .map_err(|v| refuse("points", v.to_string()))
}

/// The reference at time t along a path: the quintic Hermite between the samples around t.
pub(crate) fn path_sample(path: &TimedPath, t: f64) -> Reference {
    let h = path.period_s;
    let points = &path.points;
    let last = points.len().saturating_sub(1);
    let at = |p: &PathPoint| Reference {
        position_m: Vector2::from(p.position_m),
        velocity_m_s: Vector2::from(p.velocity_m_s),
        acceleration_m_s2: Vector2::from(p.acceleration_m_s2),
    };
    let Some(first) = points.first() else {
        return Reference {
            position_m: Vector2::zeros(),
            velocity_m_s: Vector2::zeros(),
            acceleration_m_s2: Vector2::zeros(),
        };
    };
    if t.is_nan() || t <= 0.0 {
        return at(first);
    }
    let k = (t / h).floor();
    if k >= last as f64 {
        return at(&points[last]);
    }
    let k = k as usize;
    let (a, b) = (at(&points[k]), at(&points[k + 1]));
    quintic(&a, &b, h, (t - k as f64 * h) / h)
}

/// The quintic through (p, v, a) at both ends of an interval of length h, at fraction u.
fn quintic(a: &Reference, b: &Reference, h: f64, u: f64) -> Reference {
    let (u2, u3) = (u * u, u * u * u);
    let (u4, u5) = (u3 * u, u3 * u2);
    // Basis functions of the quintic Hermite and their derivatives in u.
    let h0 = [
        1.0 - 10.0 * u3 + 15.0 * u4 - 6.0 * u5,
        -30.0 * u2 + 60.0 * u3 - 30.0 * u4,
        -60.0 * u + 180.0 * u2 - 120.0 * u3,
    ];
    let h1 = [
        u - 6.0 * u3 + 8.0 * u4 - 3.0 * u5,
        1.0 - 18.0 * u2 + 32.0 * u3 - 15.0 * u4,
        -36.0 * u + 96.0 * u2 - 60.0 * u3,
    ];
    let h2 = [
        0.5 * (u2 - 3.0 * u3 + 3.0 * u4 - u5),
        u - 4.5 * u2 + 6.0 * u3 - 2.5 * u4,
        1.0 - 9.0 * u + 18.0 * u2 - 10.0 * u3,
    ];
    let h3 = [
        0.5 * (u3 - 2.0 * u4 + u5),
        1.5 * u2 - 4.0 * u3 + 2.5 * u4,
        3.0 * u - 12.0 * u2 + 10.0 * u3,
    ];
    let h4 = [
        -4.0 * u3 + 7.0 * u4 - 3.0 * u5,
        -12.0 * u2 + 28.0 * u3 - 15.0 * u4,
        -24.0 * u + 84.0 * u2 - 60.0 * u3,
    ];
    let h5 = [
        10.0 * u3 - 15.0 * u4 + 6.0 * u5,
        30.0 * u2 - 60.0 * u3 + 30.0 * u4,
        60.0 * u - 180.0 * u2 + 120.0 * u3,
    ];
    let value = |d: usize| {
        a.position_m * h0[d]
            + a.velocity_m_s * (h * h1[d])
            + a.acceleration_m_s2 * (h * h * h2[d])
            + b.acceleration_m_s2 * (h * h * h3[d])
            + b.velocity_m_s * (h * h4[d])
            + b.position_m * h5[d]
    };
    Reference {
        position_m: value(0),
        velocity_m_s: value(1) / h,
        acceleration_m_s2: value(2) / (h * h),
    }
}

/// The path's own time τ at a trajectory time t, in closed form from the last change of the
/// rate: ρ goes from `from` to `to` over `ramp_s` by the quintic smootherstep (ρ̇ and ρ̈
/// zero at both ends), then stays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedClock {
    /// Trajectory time and path time of the last change.
    t0: f64,
    tau0: f64,
    from: f64,
    to: f64,
    ramp_s: f64,
    /// The share of the timed feed the path runs at when not paused (the override), in (0, 1].
    pub share: f64,
    pub paused: bool,
}

impl From<FeedClock> for panto_protocol::FeedState {
    fn from(c: FeedClock) -> Self {
        panto_protocol::FeedState {
            t0_s: c.t0,
            tau0_s: c.tau0,
            from: c.from,
            to: c.to,
            ramp_s: c.ramp_s,
            share: c.share,
            paused: c.paused,
        }
    }
}

impl From<panto_protocol::FeedState> for FeedClock {
    fn from(s: panto_protocol::FeedState) -> Self {
        FeedClock {
            t0: s.t0_s,
            tau0: s.tau0_s,
            from: s.from,
            to: s.to,
            ramp_s: s.ramp_s,
            share: s.share,
            paused: s.paused,
        }
    }
}

/// What a feed request asks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FeedChange {
    /// Decelerate along the path to rest, and stay there.
    Pause,
    /// Accelerate back to the override.
    Resume,
    /// Run at this share of the timed feed, in (0, 1] (a paused path keeps it for its resume).
    Override(f64),
}

impl Default for FeedClock {
    fn default() -> Self {
        FeedClock {
            t0: 0.0,
            tau0: 0.0,
            from: 1.0,
            to: 1.0,
            ramp_s: 0.0,
            share: 1.0,
            paused: false,
        }
    }
}

/// The ramps tried, each twice the one before, until one keeps every limit.
const RAMP_TRIES: u32 = 6;

impl FeedClock {
    /// (τ, ρ, ρ̇) at trajectory time `t` (not before the last change).
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let dt = (t - self.t0).max(0.0);
        let d = self.to - self.from;
        let big_t = self.ramp_s;
        if dt < big_t {
            let u = dt / big_t;
            let (u2, u3) = (u * u, u * u * u);
            let s = u3 * (10.0 - 15.0 * u + 6.0 * u2);
            let integral = u2 * u2 * (2.5 - 3.0 * u + u2);
            let slope = 30.0 * u2 * (1.0 - 2.0 * u + u2);
            (
                self.tau0 + self.from * dt + d * big_t * integral,
                self.from + d * s,
                d * slope / big_t,
            )
        } else {
            (
                self.tau0 + self.from * big_t + 0.5 * d * big_t + self.to * (dt - big_t),
                self.to,
                0.0,
            )
        }
    }

    /// The reference at trajectory time `t` along `path`.
    pub fn reference(&self, path: &TimedPath, t: f64) -> Reference {
        let (tau, rho, rho_dot) = self.at(t);
        let r = path_sample(path, tau);
        Reference {
            position_m: r.position_m,
            velocity_m_s: r.velocity_m_s * rho,
            acceleration_m_s2: r.acceleration_m_s2 * (rho * rho) + r.velocity_m_s * rho_dot,
        }
    }

    /// The clock after `change` at trajectory time `t`: a ramp from the rate reached to the new
    /// one, the shortest of [`RAMP_TRIES`] whose every sample (every `path.period_s`, to the
    /// ramp's end or the path's) `robot` accepts; refused when none does, naming the limit.
    pub fn change(
        &self,
        change: FeedChange,
        path: &TimedPath,
        robot: &panto_path::Robot,
        t: f64,
    ) -> Result<FeedClock, TrajectoryError> {
        let (share, paused) = match change {
            FeedChange::Pause => (self.share, true),
            FeedChange::Resume => (self.share, false),
            FeedChange::Override(share) => {
                if share.is_nan() || share <= 0.0 || share > 1.0 {
                    return Err(refuse(
                        "share",
                        format!("must be in (0, 1] (the path is timed at the limits), got {share}"),
                    ));
                }
                (share, self.paused)
            }
        };
        let to = if paused { 0.0 } else { share };
        let (tau, from, _) = self.at(t);
        let next = FeedClock {
            t0: t,
            tau0: tau,
            from,
            to,
            ramp_s: 0.0,
            share,
            paused,
        };
        let step = (to - from).abs();
        if step == 0.0 {
            return Ok(next);
        }
        // The ramp's own acceleration P′·ρ̇ is at most 15/8·Δρ/T times the path's speed: the
        // first ramp tried keeps it within half the acceleration limit at the speed limit.
        let l = &robot.limits;
        let shortest = (1.875 * step * l.speed_m_s / (0.5 * l.acceleration_m_s2)).max(0.01);
        let mut refusal = String::new();
        for i in 0..RAMP_TRIES {
            let ramp = FeedClock {
                ramp_s: shortest * f64::from(1u32 << i),
                ..next
            };
            match ramp.check(path, robot) {
                Ok(()) => return Ok(ramp),
                Err(v) => refusal = v,
            }
        }
        Err(refuse(
            "command",
            format!(
                "no ramp of the feed to {:.0} % within {:.2} s keeps the limits: {refusal}",
                to * 100.0,
                shortest * f64::from(1u32 << (RAMP_TRIES - 1))
            ),
        ))
    }

    /// Every sample of the ramp, to its end or the path's, within every limit.
    fn check(&self, path: &TimedPath, robot: &panto_path::Robot) -> Result<(), String> {
        let h = path.period_s;
        let end = path.duration_s();
        let n = (self.ramp_s / h).ceil() as usize + 1;
        let mut points = Vec::with_capacity(n);
        for k in 0..n {
            let t = self.t0 + k as f64 * h;
            let tau = self.at(t).0;
            let r = self.reference(path, t);
            let at = path.point_at(tau).copied().unwrap_or_default();
            points.push(PathPoint {
                position_m: r.position_m.into(),
                velocity_m_s: r.velocity_m_s.into(),
                acceleration_m_s2: r.acceleration_m_s2.into(),
                ..at
            });
            if tau >= end {
                break;
            }
        }
        robot
            .check(h, &points)
            .map(|_| ())
            .map_err(|v| v.to_string())
    }
}

/// A path's progress and feed on the controller, and where the robot is.
impl Controller {
    /// The time along the active trajectory at step `seq`: a path's own time (which a pause
    /// stops and an override slows), else the time since it started.
    pub fn path_time(&self, seq: u64) -> Option<f64> {
        let t = self.trajectory_time(seq).unwrap_or(0.0);
        let active = self.active.as_ref()?;
        Some(active.feed.map_or(t, |clock| clock.at(t).0))
    }

    /// Where the reference is at step `seq` (a trajectory's start before its first step);
    /// None when stopped.
    pub fn position_m(&self, seq: u64) -> Option<[f64; 2]> {
        let active = self.active.as_ref()?;
        let tau = self.path_time(seq)?;
        Some(active.trajectory.sample(tau).position_m.into())
    }

    /// The program line a path executes at step `seq` (0: none, or not a path).
    pub fn line(&self, seq: u64) -> u32 {
        match (
            self.active.as_ref().map(|a| &a.trajectory),
            self.path_time(seq),
        ) {
            (Some(Trajectory::Path(path)), Some(tau)) => path.point_at(tau).map_or(0, |p| p.line),
            _ => 0,
        }
    }

    /// The feed of the active path (None: no path, or its feed never changed).
    pub fn feed(&self) -> Option<FeedClock> {
        self.active.as_ref()?.feed
    }

    /// Sets the feed of the active path as a recording says it was ([`FeedClock::from`] a
    /// `Feed` event), without a check: for replay. Nothing when no path is active.
    pub fn restore_feed(&mut self, clock: FeedClock) {
        if let Some(active) = self.active.as_mut() {
            if matches!(active.trajectory, Trajectory::Path(_)) {
                active.feed = Some(clock);
            }
        }
    }

    /// Pauses, resumes or overrides the feed of the active path from step `seq` on, by a ramp
    /// that keeps every limit ([`FeedClock::change`]); refused (nothing changes) when no path
    /// moves or no ramp fits.
    pub fn change_feed(&mut self, seq: u64, change: FeedChange) -> Result<(), TrajectoryError> {
        let t = self.trajectory_time(seq).unwrap_or(0.0);
        let moving = self.motion_state(seq) == MotionState::Moving;
        let robot = panto_path::Robot::new(&self.nominal, &self.control, &self.limits);
        let active = match self.active.as_mut() {
            Some(a) if moving && matches!(a.trajectory, Trajectory::Path(_)) => a,
            _ => {
                return Err(refuse(
                    "command",
                    "no path is moving: pause, resume and override act on a path",
                ))
            }
        };
        let Trajectory::Path(path) = &active.trajectory else {
            return Err(refuse("command", "no path is moving"));
        };
        let clock = active.feed.unwrap_or_default();
        active.feed = Some(clock.change(change, path, &robot, t)?);
        Ok(())
    }

    /// Where the PSD reading of `sensors` puts the end effector.
    pub fn measured_position_m(&self, sensors: &Sensors) -> [f64; 2] {
        psd_position(&self.sensor, sensors.psd_counts).into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_model::Config;

    fn square() -> (panto_path::Robot, TimedPath) {
        let config = Config::default_config().unwrap();
        let robot = panto_path::Robot::from_config(&config);
        let c = Vector2::new(0.015, 0.065);
        let mut program = panto_path::shapes::square(c, 0.004, 0.2e-3);
        let from = program.start.take().unwrap();
        let path = panto_path::time(&robot, &program, from).unwrap();
        (robot, path)
    }

    #[test]
    fn the_clock_is_the_path_time_until_a_change_and_continuous_through_a_ramp() {
        let clock = FeedClock::default();
        assert_eq!(clock.at(0.7), (0.7, 1.0, 0.0));
        let ramp = FeedClock {
            t0: 1.0,
            tau0: 1.0,
            from: 1.0,
            to: 0.0,
            ramp_s: 0.5,
            share: 1.0,
            paused: true,
        };
        // τ by the closed form against a fine sum of ρ, and ρ̇ against ρ's differences.
        let h = 1e-5;
        let mut tau = 1.0;
        for k in 0..70_000 {
            let t = 1.0 + k as f64 * h;
            let (closed, rho, rho_dot) = ramp.at(t);
            assert!((closed - tau).abs() < 1e-9, "t = {t}: {closed} vs {tau}");
            let (_, next, _) = ramp.at(t + h);
            assert!((next - rho - rho_dot * h).abs() < 1e-8, "t = {t}");
            tau += 0.5 * (rho + next) * h;
        }
        // Stopped half a ramp's worth of time further: 1 + 0.5·0.5.
        assert!((ramp.at(5.0).0 - 1.25).abs() < 1e-12);
        assert_eq!(ramp.at(5.0).1, 0.0);
    }

    /// The largest acceleration of the path's reference sampled every 0.1 ms: between its
    /// 1 ms samples the quintic overshoots where the curvature steps (a blend's tangent points).
    fn finest_acceleration(path: &TimedPath) -> f64 {
        let n = (path.duration_s() / 1e-4) as usize;
        (0..n)
            .map(|k| path_sample(path, k as f64 * 1e-4).acceleration_m_s2.norm())
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_pause_decelerates_along_the_path_within_the_limits_and_a_resume_goes_on() {
        let (robot, path) = square();
        let between = finest_acceleration(&path);
        assert!(between < 1.1 * robot.limits.acceleration_m_s2, "{between}");
        let t = 0.3 * path.duration_s();
        let paused = FeedClock::default()
            .change(FeedChange::Pause, &path, &robot, t)
            .unwrap();
        assert!(paused.paused && paused.ramp_s > 0.0);
        // Every sample of the ramp was checked; the speed falls to zero and stays there.
        for k in 0..=((paused.ramp_s / 1e-4) as usize) {
            let r = paused.reference(&path, t + k as f64 * 1e-4);
            let speed = r.velocity_m_s.norm();
            assert!(speed <= robot.limits.speed_m_s);
            // Within the limit at the path's samples (every 1 ms, where a whole path is
            // checked); in between, no more than the path's own reference asks.
            let a = r.acceleration_m_s2.norm();
            let bound = match k % 10 {
                0 => robot.limits.acceleration_m_s2,
                _ => between,
            };
            assert!(a <= bound * 1.000_001, "k = {k}: {a} m/s²");
            // On the path: the position is the path's at the clock's τ.
            let tau = paused.at(t + k as f64 * 1e-4).0;
            assert_eq!(r.position_m, path_sample(&path, tau).position_m);
            // Never faster than the path itself at that point.
            let own = path_sample(&path, tau).velocity_m_s.norm();
            assert!(speed <= own * (1.0 + 1e-12), "k = {k}");
        }
        let rest = paused.reference(&path, t + paused.ramp_s + 1.0);
        assert_eq!(rest.velocity_m_s.norm(), 0.0);
        let held = paused.at(t + paused.ramp_s + 1.0).0;
        assert_eq!(paused.at(t + paused.ramp_s + 5.0).0, held);
        // Resumed later: on again at full feed, to the path's end.
        let t2 = t + paused.ramp_s + 1.0;
        let resumed = paused
            .change(FeedChange::Resume, &path, &robot, t2)
            .unwrap();
        assert!(!resumed.paused);
        let later = t2 + resumed.ramp_s + 0.1;
        let (tau, rho, _) = resumed.at(later);
        assert_eq!(rho, 1.0);
        assert!(tau > held && tau < path.duration_s());
    }

    #[test]
    fn an_override_slows_the_path_and_is_refused_outside_its_range() {
        let (robot, path) = square();
        let half = FeedClock::default()
            .change(FeedChange::Override(0.5), &path, &robot, 0.0)
            .unwrap();
        // From rest at the start: the path's time runs at half the rate after the ramp.
        let end = path.duration_s();
        let (tau, rho, _) = half.at(half.ramp_s + 1.0);
        assert_eq!(rho, 0.5);
        assert!(tau < end);
        let time_at_half = half.ramp_s + 2.0 * (end - half.at(half.ramp_s).0);
        assert!((half.at(time_at_half).0 - end).abs() < 1e-9);
        for share in [0.0, -0.5, 1.5, f64::NAN] {
            let refused = FeedClock::default()
                .change(FeedChange::Override(share), &path, &robot, 0.0)
                .unwrap_err();
            assert_eq!(refused.field, "share", "{share}: {refused}");
        }
        // Paused, an override is kept for the resume.
        let paused = half
            .change(FeedChange::Pause, &path, &robot, 1.0)
            .unwrap()
            .change(FeedChange::Override(0.8), &path, &robot, 3.0)
            .unwrap();
        assert!(paused.paused);
        assert_eq!((paused.share, paused.at(9.0).1), (0.8, 0.0));
    }
}
