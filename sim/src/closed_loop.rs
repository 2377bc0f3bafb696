//! The whole loop in one process: plant, observer and controller stepped in lockstep exactly
//! as the distributed nodes are (ARCHITECTURE.md, *Data flow of one lockstep period*): Sensors(k) → Estimate(k) → the controller
//! uses Estimate(k − d) → Command(k) → the plant integrates one period.

use std::collections::VecDeque;

use nalgebra::Vector2;
use panto_controller::{Controller, Mode, StabilityError, Trajectory, TrajectoryError};
use panto_model::isa::Isa;
use panto_model::Config;
use panto_observer::Observer;
use panto_plant_sim::{Plant, PlantError};
use panto_protocol::{Command, Estimate, Sensors, Truth};

/// Why a closed loop cannot be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LoopError {
    #[error("plant: {0}")]
    Plant(PlantError),
    #[error("trajectory.{0}")]
    Trajectory(TrajectoryError),
    #[error("{0}")]
    Unstable(StabilityError),
}

// Plain `From` impls rather than `#[from]`: the message already contains the inner error, and a
// source would make `{:#}` print it twice.
impl From<PlantError> for LoopError {
    fn from(e: PlantError) -> Self {
        LoopError::Plant(e)
    }
}

impl From<TrajectoryError> for LoopError {
    fn from(e: TrajectoryError) -> Self {
        LoopError::Trajectory(e)
    }
}

impl From<StabilityError> for LoopError {
    fn from(e: StabilityError) -> Self {
        LoopError::Unstable(e)
    }
}

/// One step of the loop, as a recorder would see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    pub sensors: Sensors,
    pub truth: Truth,
    pub estimate: Estimate,
    pub command: Command,
}

/// Plant, observer and controller of one robot, in lockstep.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    pub plant: Plant,
    pub observer: Observer,
    pub controller: Controller,
    delay_steps: usize,
    estimates: VecDeque<Estimate>,
}

impl ClosedLoop {
    /// The configured robot at rest at the start of `trajectory`, controller in `mode`.
    pub fn new(
        config: &Config,
        mode: Mode,
        trajectory: Trajectory,
        seed: u64,
    ) -> Result<Self, LoopError> {
        let mut controller = Controller::from_config(config, mode)?;
        let start = trajectory.sample(0.0).position_m;
        controller.set_trajectory(trajectory)?;
        let plant = Plant::from_config(config, start.into(), seed)?;
        let delay_steps = config.control.estimate_delay_steps as usize;
        Ok(ClosedLoop {
            plant,
            observer: Observer::from_config(config),
            controller,
            delay_steps,
            estimates: VecDeque::with_capacity(delay_steps + 1),
        })
    }

    /// Runs one control period and returns what crossed the (virtual) bus.
    pub fn step(&mut self) -> StepRecord {
        let sensors = self.plant.sensors();
        let truth = self.plant.truth();
        let estimate = self.observer.step(&sensors);
        self.estimates.push_back(estimate);
        // Estimate(k − d) once the observer has produced it.
        let delayed = if self.estimates.len() > self.delay_steps {
            self.estimates.pop_front()
        } else {
            None
        };
        let command = self.controller.step(&sensors, delayed.as_ref());
        self.plant.step(&command);
        StepRecord {
            sensors,
            truth,
            estimate,
            command,
        }
    }

    /// Runs the step code of all three compiled for `isa` ([`panto_model::isa`]).
    pub fn set_isa(&mut self, isa: Isa) {
        self.plant.set_isa(isa);
        self.observer.set_isa(isa);
        self.controller.set_isa(isa);
    }

    /// True end-effector position at the current step.
    pub fn position_m(&self) -> Vector2<f64> {
        Vector2::from(self.plant.truth().position_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::circle;
    use panto_controller::Case;

    /// The copies compiled for the instruction set detected here (AVX2 on most x86-64) and for
    /// the baseline give the same bits, step by step, for both measurements. On a CPU without
    /// AVX2 both are the baseline and this compares it with itself.
    #[test]
    fn the_detected_instruction_set_and_the_baseline_give_the_same_bits() {
        let config = Config::default_config().unwrap();
        let trajectory = Trajectory::Circle(circle(&config, 50e-6));
        for case in [Case::JointDob, Case::TaskDob] {
            let detected = Isa::detect();
            let mut fast = ClosedLoop::new(&config, case.mode(), trajectory.clone(), 1).unwrap();
            fast.set_isa(detected);
            let mut baseline = fast.clone();
            baseline.set_isa(Isa::baseline());
            for k in 0..3_000 {
                let (a, b) = (fast.step(), baseline.step());
                assert!(
                    format!("{a:?}") == format!("{b:?}"),
                    "{} on {}, step {k}: {a:?} vs {b:?}",
                    case.name(),
                    detected.name()
                );
            }
        }
    }

    /// The task DOB keeps no joint reference; a joint law that takes over mid-circle starts
    /// one at the reference point and tracks from there, without a jump.
    #[test]
    fn a_joint_law_taking_over_from_the_task_dob_tracks_at_once() {
        let config = Config::default_config().unwrap();
        let trajectory = Trajectory::Circle(circle(&config, 50e-6));
        let mut sim =
            ClosedLoop::new(&config, Case::TaskDob.mode(), trajectory.clone(), 1).unwrap();
        let ts = config.control.period_s();
        let worst = |sim: &mut ClosedLoop, steps: u64| {
            let mut worst = 0.0f64;
            for _ in 0..steps {
                let record = sim.step();
                let t = record.sensors.header.seq as f64 * ts;
                let reference = Vector2::from(trajectory.sample(t).position_m);
                worst = worst.max((Vector2::from(record.truth.position_m) - reference).norm());
            }
            worst
        };
        worst(&mut sim, 7_000);
        let task_dob = worst(&mut sim, 1_000);
        sim.controller.set_mode(Case::TaskPd.mode()).unwrap();
        let first = worst(&mut sim, 100);
        let later = worst(&mut sim, 2_000);
        assert_eq!(sim.controller.stats().faults, 0);
        assert!(task_dob < 1e-6, "task DOB {task_dob:e} m");
        // 0.33, 1.6 and 8.3 µm: the PD's error grows as the DOB's compensation fades out.
        assert!(first < 3e-6, "first 10 ms of task PD {first:e} m");
        assert!(later < 15e-6, "task PD {later:e} m");
    }
}
