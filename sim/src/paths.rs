//! Any timed path, in-process: the closed loop follows it, scored against the plant's truth
//! on the feed moves (rapids and approaches reported beside), with what the truth asked of the
//! limits.

use std::sync::Arc;

use nalgebra::Vector2;
use panto_controller::{Case, Trajectory};
use panto_model::Config;
use panto_path::TimedPath;
use panto_protocol::Truth;
use serde::Serialize;

use crate::closed_loop::{ClosedLoop, LoopError, StepRecord};
use crate::metrics::{ErrorStats, ErrorSummary};

/// How long an in-process run holds at its start before the path: a fresh loop's DOB fades in
/// over `control.dob_fade_s` (a running stack would already be holding).
pub const SETTLE_S: f64 = 0.05;

/// Reads a path file (G-code or CSV); a refusal names the file and its line.
pub fn read(
    file: &std::path::Path,
    options: &panto_path::ReadOptions,
    from: Vector2<f64>,
) -> Result<panto_path::Program, String> {
    let name = file.display().to_string();
    let text = std::fs::read_to_string(file).map_err(|e| format!("{name}: {e}"))?;
    panto_path::read_file(&name, &text, options, from).map_err(|e| format!("{name}: {e}"))
}

/// Reads and times a path file for `config`'s robot, from `from` (an approach move goes first
/// when the file's path starts elsewhere).
pub fn load(
    config: &Config,
    file: &std::path::Path,
    options: &panto_path::ReadOptions,
    from: Vector2<f64>,
) -> Result<TimedPath, String> {
    let program = read(file, options, from)?;
    let robot = panto_path::Robot::from_config(config);
    panto_path::time(&robot, &program, from).map_err(|e| format!("{}: {e}", file.display()))
}

/// `program` timed from `from` for an in-process run: [`SETTLE_S`] at rest first.
pub fn settled(
    config: &Config,
    mut program: panto_path::Program,
    from: Vector2<f64>,
) -> Result<TimedPath, panto_path::PathError> {
    program.steps.insert(
        0,
        panto_path::Step::Dwell {
            seconds: SETTLE_S,
            line: 0,
        },
    );
    // From the settling hold, the approach (if any) goes to the program's start.
    let start = program.start.take();
    if let Some(start) = start {
        program
            .steps
            .insert(1, panto_path::Step::Rapid { to: start, line: 0 });
    }
    panto_path::time(&panto_path::Robot::from_config(config), &program, from)
}

/// Result of one case on one path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PathResult {
    pub case: &'static str,
    pub path: String,
    /// Error along the feed moves.
    pub feed: ErrorSummary,
    /// Error along the rapids and the approach (None: the path has none).
    pub rapid: Option<ErrorSummary>,
    pub duration_s: f64,
    /// What the plant's truth did: peak end-effector speed, joint speeds, applied current
    /// (the truth's torque over the torque constant and gear).
    pub peak_speed_m_s: f64,
    pub peak_joint_speed_rad_s: f64,
    pub peak_current_a: f64,
    pub saturated_steps: u64,
    pub faults: u64,
    pub steps: u64,
}

/// Scores a run along a path from the plant's truth at each step: the error against the
/// reference on the feed moves and on the rapids, and what the truth asked of the limits. The
/// same scoring in-process and across processes.
#[derive(Debug, Clone)]
pub struct PathScorer {
    path: Arc<TimedPath>,
    trajectory: Trajectory,
    period_s: f64,
    torque_per_amp: f64,
    /// Steps of the run: steps 0..=round(duration/Ts), as the controller counts them.
    pub steps: u64,
    feed: ErrorStats,
    rapid: ErrorStats,
    peak_speed: f64,
    peak_joint: f64,
    peak_current: f64,
    last: Option<(u64, Vector2<f64>)>,
}

impl PathScorer {
    pub fn new(config: &Config, path: &Arc<TimedPath>) -> PathScorer {
        let period_s = config.control.period_s();
        let steps = (path.duration_s() / period_s).round() as u64 + 1;
        PathScorer {
            path: Arc::clone(path),
            trajectory: Trajectory::Path(Arc::clone(path)),
            period_s,
            torque_per_amp: config.robot.gear_ratio * config.robot.torque_constant_nm_per_a,
            steps,
            feed: ErrorStats::with_capacity(steps as usize),
            rapid: ErrorStats::with_capacity(0),
            peak_speed: 0.0,
            peak_joint: 0.0,
            peak_current: 0.0,
            last: None,
        }
    }

    /// The truth of step `k` of the run (steps may be missing); returns the reference there.
    pub fn push(&mut self, k: u64, truth: &Truth) -> [f64; 2] {
        let t = k as f64 * self.period_s;
        let reference = self.trajectory.sample(t).position_m;
        let p = Vector2::from(truth.position_m);
        if k < self.steps {
            let rapid = self.path.point_at(t).is_some_and(|point| point.rapid);
            match rapid {
                true => self.rapid.push(p - reference),
                false => self.feed.push(p - reference),
            }
        }
        if let Some((_, before)) = self.last.filter(|(j, _)| *j + 1 == k) {
            self.peak_speed = self.peak_speed.max((p - before).norm() / self.period_s);
        }
        self.last = Some((k, p));
        for j in 0..2 {
            self.peak_joint = self.peak_joint.max(truth.qd_rad_s[j].abs());
            self.peak_current = self
                .peak_current
                .max((truth.torque_nm[j] / self.torque_per_amp).abs());
        }
        reference.into()
    }

    /// The result, with the controller's counts of saturated and faulty steps.
    pub fn result(self, case: Case, name: &str, saturated_steps: u64, faults: u64) -> PathResult {
        PathResult {
            case: case.name(),
            path: name.to_string(),
            feed: self.feed.summary(),
            rapid: Some(self.rapid.summary()).filter(|r| r.samples > 0),
            duration_s: self.path.duration_s(),
            peak_speed_m_s: self.peak_speed,
            peak_joint_speed_rad_s: self.peak_joint,
            peak_current_a: self.peak_current,
            saturated_steps,
            faults,
            steps: self.steps,
        }
    }
}

/// Runs `case` along `path` from rest at its start; `on_step` sees every step.
pub fn run_path_with(
    config: &Config,
    case: Case,
    name: &str,
    path: &Arc<TimedPath>,
    seed: u64,
    mut on_step: impl FnMut(&StepRecord, [f64; 2]),
) -> Result<PathResult, LoopError> {
    let trajectory = Trajectory::Path(Arc::clone(path));
    let mut sim = ClosedLoop::new(config, case.mode(), trajectory, seed)?;
    let mut scorer = PathScorer::new(config, path);
    for k in 0..scorer.steps {
        let record = sim.step();
        let reference = scorer.push(k, &record.truth);
        on_step(&record, reference);
    }
    let stats = sim.controller.stats();
    Ok(scorer.result(case, name, stats.saturated, stats.faults))
}

pub fn run_path(
    config: &Config,
    case: Case,
    name: &str,
    path: &Arc<TimedPath>,
    seed: u64,
) -> Result<PathResult, LoopError> {
    run_path_with(config, case, name, path, seed, |_, _| {})
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_path::{shapes, Program};

    /// The four paths of the README, each from rest after a settling hold (the DOB fades in
    /// when the loop starts), timed under the shipped limits.
    fn paths(config: &Config) -> Vec<(&'static str, Arc<TimedPath>)> {
        let c = Vector2::new(0.015, 0.065);
        let part = panto_path::read_file(
            "part.ngc",
            include_str!("../../examples/paths/part.ngc"),
            &panto_path::ReadOptions {
                tolerance_m: config.limits.blend_tolerance_m,
                ignore_tool_words: false,
            },
            c,
        )
        .unwrap();
        let cases: [(&str, Program, Vector2<f64>); 4] = [
            (
                "square",
                shapes::square(c, 0.01, 0.2e-3),
                c - Vector2::new(0.0, 0.005),
            ),
            ("figure-eight", shapes::figure_eight(c, 0.01, 0.006), c),
            (
                "move 20 mm",
                shapes::point_to_point(c + Vector2::new(0.01, 0.0)),
                c - Vector2::new(0.01, 0.0),
            ),
            ("part.ngc", part, c),
        ];
        cases
            .into_iter()
            .map(|(name, mut program, from)| {
                // The test's own starts: no approach.
                program.start = None;
                (name, Arc::new(settled(config, program, from).unwrap()))
            })
            .collect()
    }

    /// Task-space measurement with the DOB follows any path within 1.5 µm on the uncertain
    /// robot, the joint-space loop at least ten times worse; the plant's truth keeps the
    /// current and speed limits; another set of link-length errors changes the task-space
    /// error by at most 10 %.
    #[test]
    fn any_path_is_tracked_within_a_micrometre_and_a_half_whatever_the_link_errors() {
        let config = Config::default_config().unwrap();
        let mut other = config;
        other.uncertainty.delta_l_m = [-0.2e-3, 0.1e-3, 0.2e-3, -0.3e-3, 0.2e-3];
        for (name, path) in paths(&config) {
            let task = run_path(&config, Case::TaskDob, name, &path, 1).unwrap();
            let joint = run_path(&config, Case::JointDob, name, &path, 1).unwrap();
            let moved = run_path(&other, Case::TaskDob, name, &path, 1).unwrap();
            let (t, j, m) = (task.feed.max_um, joint.feed.max_um, moved.feed.max_um);
            eprintln!(
                "{name}: task-dob rms {:.3} max {t:.3} µm (other Δl: max {m:.3}), joint-dob rms {:.1} max {j:.1} µm; {:.2} s, truth {:.2} mm/s, {:.3} rad/s, {:.3} A",
                task.feed.rms_um,
                joint.feed.rms_um,
                task.duration_s,
                task.peak_speed_m_s * 1e3,
                task.peak_joint_speed_rad_s,
                task.peak_current_a
            );
            assert!(t <= 1.5, "{name}: task-dob max {t} µm");
            assert!(j >= 10.0 * t, "{name}: joint {j} µm, task {t} µm");
            // The RMS (the max of a few hundred noisy samples moves by more than the loop does).
            let (tr, mr) = (task.feed.rms_um, moved.feed.rms_um);
            eprintln!("  other Δl: rms {tr:.3} → {mr:.3} µm");
            assert!(
                (mr - tr).abs() <= 0.1 * tr,
                "{name}: Δl changed the RMS {tr} → {mr} µm"
            );
            assert!(m <= 1.5, "{name}: other Δl, max {m} µm");
            let l = &config.limits;
            assert!(task.peak_current_a <= config.robot.current_limit_a);
            assert!(joint.peak_current_a <= config.robot.current_limit_a);
            assert!(
                task.peak_speed_m_s <= l.speed_m_s,
                "{name}: {} m/s",
                task.peak_speed_m_s
            );
            assert!(task.peak_joint_speed_rad_s <= l.joint_speed_rad_s);
            assert_eq!((task.saturated_steps, task.faults), (0, 0));
        }
    }

    /// A pause mid-path decelerates along it to rest and holds there; the resume goes on to
    /// the end; an override at 50 % takes the rest of the path twice as long: the task-space
    /// DOB tracks every reference within 1.5 µm, the truth within the speed and current limits.
    #[test]
    fn a_path_paused_resumed_and_overridden_is_tracked_within_a_micrometre_and_a_half() {
        use panto_controller::FeedChange;
        let config = Config::default_config().unwrap();
        let c = Vector2::new(0.015, 0.065);
        let mut program = shapes::square(c, 0.004, 0.2e-3);
        let from = program.start.take().unwrap();
        let path = Arc::new(settled(&config, program, from).unwrap());
        let plain = (path.duration_s() * config.control.rate_hz).round() as u64;
        let run = |changes: &[(u64, FeedChange)]| {
            let trajectory = Trajectory::Path(Arc::clone(&path));
            let mut sim = ClosedLoop::new(&config, Case::TaskDob.mode(), trajectory, 1).unwrap();
            let (mut worst, mut peak_speed, mut peak_current) = (0.0f64, 0.0f64, 0.0f64);
            let mut last: Option<Vector2<f64>> = None;
            let mut slowest_while_paused = f64::INFINITY;
            let ts = config.control.period_s();
            for k in 0..20 * plain {
                for (at, change) in changes {
                    if *at == k {
                        sim.controller.change_feed(k, *change).unwrap();
                    }
                }
                let record = sim.step();
                let reference = Vector2::from(sim.controller.position_m(k).unwrap());
                let p = Vector2::from(record.truth.position_m);
                worst = worst.max((p - reference).norm());
                if let Some(before) = last {
                    let speed = (p - before).norm() / ts;
                    peak_speed = peak_speed.max(speed);
                    if sim.controller.feed().is_some_and(|f| f.paused) {
                        slowest_while_paused = slowest_while_paused.min(speed);
                    }
                }
                last = Some(p);
                for j in 0..2 {
                    peak_current = peak_current.max(record.command.current_a[j].abs());
                }
                if sim.controller.motion_state(k + 1) == panto_protocol::MotionState::Done {
                    return (
                        k + 1,
                        worst * 1e6,
                        peak_speed,
                        peak_current,
                        slowest_while_paused,
                    );
                }
            }
            panic!("the path did not end");
        };
        let l = &config.limits;
        let pause_at = plain / 3;
        let hold = (2.0 * config.control.rate_hz) as u64;
        let (steps, worst, speed, current, slowest) = run(&[
            (pause_at, FeedChange::Pause),
            (pause_at + hold, FeedChange::Resume),
        ]);
        eprintln!("paused 2 s: {steps} steps (plain {plain}), max {worst:.3} µm, {:.2} mm/s, {current:.3} A", speed * 1e3);
        assert!(worst <= 1.5, "paused: max {worst} µm");
        assert!(speed <= l.speed_m_s && current <= config.robot.current_limit_a);
        // At rest while paused (the truth's speed is its noise-free motion).
        assert!(slowest < 1e-6, "slowest while paused {slowest} m/s");
        // The pause lasted its 2 s, less the ramps' share of it.
        assert!(
            steps > plain + hold / 2 && steps < plain + hold + plain,
            "{steps}"
        );
        let (slow, worst, speed, current, _) = run(&[(0, FeedChange::Override(0.5))]);
        eprintln!(
            "at 50 %: {slow} steps (plain {plain}), max {worst:.3} µm, {:.2} mm/s, {current:.3} A",
            speed * 1e3
        );
        assert!(worst <= 1.5, "at 50 %: max {worst} µm");
        assert!(speed <= 0.51 * l.speed_m_s, "{speed} m/s at 50 %");
        // Twice as long, less what the ramp from full feed to half (0.375 s at the shipped
        // limits, at 75 % on average) saves.
        let ratio = slow as f64 / plain as f64;
        assert!(
            (1.85..2.0).contains(&ratio),
            "50 % took {ratio} times as long"
        );
    }
}
