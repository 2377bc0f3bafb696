//! The paper's experiment, in-process: the four cases on small circles, with the configured
//! kinematic and dynamic uncertainty, scored against the plant's ground truth.

use std::str::FromStr;

use nalgebra::Vector2;
use panto_controller::{Case, Circle, Trajectory};
use panto_model::units::parse_length_m;
use panto_model::Config;
use panto_plant_sim::Integrator;
use serde::Serialize;

use crate::closed_loop::{ClosedLoop, LoopError, StepRecord};
use crate::metrics::{ErrorStats, ErrorSummary};

/// A circle size named as on the command line: `d100um` (diameter) or `r50um` (radius).
#[derive(Debug, Clone, PartialEq)]
pub struct CircleSpec {
    pub name: String,
    pub radius_m: f64,
}

/// The paper's circles: the 100 µm-diameter circle of Fig. 8/9 and the 50 µm-radius circle of
/// its text (the same size, described both ways in the paper).
pub const DEFAULT_CIRCLES: [&str; 2] = ["d100um", "r50um"];

impl FromStr for CircleSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            format!(
                "circle {s:?}: expected d<diameter> or r<radius> with a unit, e.g. d100um or r50um"
            )
        };
        let (kind, size) = s.split_at(s.char_indices().nth(1).map_or(s.len(), |(i, _)| i));
        let length = parse_length_m(size).map_err(|_| bad())?;
        if length <= 0.0 {
            return Err(bad());
        }
        let radius_m = match kind {
            "d" => length / 2.0,
            "r" => length,
            _ => return Err(bad()),
        };
        Ok(CircleSpec {
            name: s.to_string(),
            radius_m,
        })
    }
}

/// Result of one case on one circle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseResult {
    pub case: &'static str,
    pub circle: String,
    #[serde(flatten)]
    pub error: ErrorSummary,
    pub rate_hz: f64,
    pub seed: u64,
    pub steps: u64,
    /// Steps in which the controller clipped its command at the current limit.
    pub saturated_steps: u64,
    /// Steps the controller could not compute (zero current sent).
    pub faults: u64,
}

/// The circle the experiments run: configured centre, period, turns and ramp.
pub fn circle(config: &Config, radius_m: f64) -> Circle {
    let t = &config.trajectory;
    Circle {
        center_m: t.center_m,
        radius_m,
        period_s: t.period_s,
        turns: t.turns,
        ramp_s: t.ramp_s,
    }
}

/// Scores a run the same way in-process and across processes: the true position at step k
/// against the reference at k·Ts, for k from one period after the start to the end.
#[derive(Debug, Clone)]
pub struct Scorer {
    trajectory: Trajectory,
    period_s: f64,
    first_scored: u64,
    /// Steps of the run: k = 0..steps.
    pub steps: u64,
    errors: ErrorStats,
}

impl Scorer {
    pub fn new(circle: Circle, period_s: f64) -> Self {
        let steps = (circle.duration_s() / period_s).round() as u64 + 1;
        let first_scored = (circle.period_s / period_s).round() as u64;
        Scorer {
            trajectory: Trajectory::Circle(circle),
            period_s,
            first_scored,
            steps,
            errors: ErrorStats::with_capacity(steps.saturating_sub(first_scored) as usize),
        }
    }

    /// Adds the true position at step k (k counted from the trajectory's start).
    pub fn push(&mut self, k: u64, position_m: [f64; 2]) {
        if k >= self.first_scored && k < self.steps {
            let reference = self.trajectory.sample(k as f64 * self.period_s).position_m;
            self.errors.push(Vector2::from(position_m) - reference);
        }
    }

    pub fn summary(&self) -> ErrorSummary {
        self.errors.summary()
    }

    /// The first step that is scored.
    pub fn first_scored(&self) -> u64 {
        self.first_scored
    }
}

/// Runs one case; `on_step` sees every step (for recording or determinism checks).
pub fn run_case_with(
    config: &Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
    on_step: impl FnMut(&StepRecord),
) -> Result<CaseResult, LoopError> {
    run_case_on(config, case, spec, seed, Integrator::Fast, on_step)
}

/// As [`run_case_with`], the truth integrated with `integrator` (the textbook form is the
/// reference the fast one is measured against: same results to rounding).
pub fn run_case_on(
    config: &Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
    integrator: Integrator,
    mut on_step: impl FnMut(&StepRecord),
) -> Result<CaseResult, LoopError> {
    let circle = circle(config, spec.radius_m);
    let trajectory = Trajectory::Circle(circle);
    let mut sim = ClosedLoop::new(config, case.mode(), trajectory, seed)?;
    sim.plant.set_integrator(integrator);
    let mut scorer = Scorer::new(circle, config.control.period_s());
    let steps = scorer.steps;
    for k in 0..steps {
        let record = sim.step();
        scorer.push(k, record.truth.position_m);
        on_step(&record);
    }
    let stats = sim.controller.stats();
    Ok(CaseResult {
        case: case.name(),
        circle: spec.name.clone(),
        error: scorer.summary(),
        rate_hz: config.control.rate_hz,
        seed,
        steps,
        saturated_steps: stats.saturated,
        faults: stats.faults,
    })
}

pub fn run_case(
    config: &Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
) -> Result<CaseResult, LoopError> {
    run_case_with(config, case, spec, seed, |_| {})
}

/// Every requested case on every requested circle, circles outermost.
pub fn run_experiment(
    config: &Config,
    cases: &[Case],
    circles: &[CircleSpec],
    seed: u64,
) -> Result<Vec<CaseResult>, LoopError> {
    let mut results = Vec::with_capacity(cases.len() * circles.len());
    for spec in circles {
        for &case in cases {
            results.push(run_case(config, case, spec, seed)?);
        }
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_specs() {
        let d: CircleSpec = "d100um".parse().unwrap();
        assert!((d.radius_m - 50e-6).abs() < 1e-18);
        let r: CircleSpec = "r50um".parse().unwrap();
        assert!((r.radius_m - 50e-6).abs() < 1e-18);
        assert!((CircleSpec::from_str("d1mm").unwrap().radius_m - 0.5e-3).abs() < 1e-15);
        for bad in ["x100um", "d100", "", "d", "r-5um", "rµm"] {
            assert!(CircleSpec::from_str(bad).is_err(), "{bad}");
        }
    }
}
