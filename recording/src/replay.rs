//! Replay: the recorded Sensors and Estimates fed to a controller in-process, which must give
//! the recorded Commands bit for bit.
//!
//! A run replays from the controller's `Fresh` event (its start, a reset, a plant restart):
//! a new controller in the recorded mode and gains, then each recorded change at the step it
//! was stamped with, each Command(k) computed from Sensors(k) and the estimate the recorded
//! command says it used. The configuration is the one the controller announced with its start
//! (in the `Fresh` event), unless one is given to replay against.

use panto_controller::requests::{apply_config, apply_trajectory};
use panto_controller::{Controller, Mode, Trajectory};
use panto_model::Config;
use panto_protocol::{Command, ControllerChange, Header, TrajectoryCommand, TrajectoryRequest};
use serde::Serialize;

use crate::derived::RecordedPaths;
use crate::recording::RunRecord;

/// Why a run cannot be replayed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "run {epoch}: the recording does not hold the controller's start (record from before a \
         reset or before the controller starts)"
    )]
    NoStart { epoch: u32 },
    #[error("run {epoch}: Sensors({seq}) answered by a recorded command is not in the recording")]
    MissingSensors { epoch: u32, seq: u64 },
    #[error("run {epoch}: Estimate({estimate}) used by Command({seq}) is not in the recording")]
    MissingEstimate { epoch: u32, seq: u64, estimate: u64 },
    #[error("run {epoch}: {missing} commands missing between steps {first} and {last} (lockstep commands every step)")]
    Gaps {
        epoch: u32,
        missing: u64,
        first: u64,
        last: u64,
    },
    #[error("run {epoch}: the recorded configuration does not apply here: {reason}")]
    Config { epoch: u32, reason: String },
}

/// The first command that differs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Mismatch {
    pub seq: u64,
    pub recorded_current_a: [f64; 2],
    pub replayed_current_a: [f64; 2],
    pub recorded_estimate_seq: Option<u64>,
    pub replayed_estimate_seq: Option<u64>,
}

/// Outcome of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReplay {
    pub epoch: u32,
    /// Commands compared (up to and including the first mismatch).
    pub commands: u64,
    pub first_step: u64,
    pub last_step: u64,
    /// Commands at the very end of the file, past its last Sensors (or past its last estimate,
    /// for one that used an estimate): the recording stopped while their inputs, which come by
    /// another route, were still on the way. Not compared; a hole earlier in the run is an
    /// error instead.
    pub cut_at_end: u64,
    pub mismatch: Option<Mismatch>,
}

impl RunReplay {
    pub fn identical(&self) -> bool {
        self.mismatch.is_none()
    }
}

fn same(a: &Command, b: &Command) -> bool {
    a.header == b.header
        && a.estimate_seq == b.estimate_seq
        && a.current_a[0].to_bits() == b.current_a[0].to_bits()
        && a.current_a[1].to_bits() == b.current_a[1].to_bits()
}

/// Replays one run; `progress(done, total)` is called now and then.
/// The configuration a run's controller started with, from its first `Fresh` event.
pub fn recorded_config(run: &RunRecord) -> Result<Config, ReplayError> {
    let epoch = run.epoch;
    let toml = run
        .events
        .iter()
        .find_map(|e| match &e.change {
            ControllerChange::Fresh { config_toml, .. } => Some(config_toml),
            _ => None,
        })
        .ok_or(ReplayError::NoStart { epoch })?;
    Config::from_toml_str(toml, "the recorded configuration").map_err(|e| ReplayError::Config {
        epoch,
        reason: e.to_string(),
    })
}

/// Replays one run against `config` (None: the recorded one); `progress(done, total)` is
/// called now and then.
pub fn replay_run(
    run: &RunRecord,
    config: Option<&Config>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<RunReplay, ReplayError> {
    let epoch = run.epoch;
    let start = run
        .events
        .iter()
        .position(|e| matches!(e.change, ControllerChange::Fresh { .. }))
        .ok_or(ReplayError::NoStart { epoch })?;
    let events = &run.events[start..];
    let from = events[0].header.seq;
    let ControllerChange::Fresh { lockstep, .. } = events[0].change else {
        return Err(ReplayError::NoStart { epoch });
    };
    let config = match config {
        Some(c) => *c,
        None => recorded_config(run)?,
    };
    let (commands, cut_at_end) = replayable_commands(run, from);
    if commands.is_empty() {
        return Ok(RunReplay {
            epoch,
            commands: 0,
            first_step: from,
            last_step: from,
            cut_at_end,
            mismatch: None,
        });
    }
    let (first, last) = match (commands.first(), commands.last()) {
        (Some(a), Some(b)) => (a.header.seq, b.header.seq),
        _ => (from, from),
    };
    if lockstep {
        no_gaps(epoch, &commands, first, last)?;
    }
    let mut controller: Option<Controller> = None;
    let mut paths = RecordedPaths::default();
    let mut next_event = 0;
    let total = commands.len() as u64;
    for (done, recorded) in commands.iter().enumerate() {
        let seq = recorded.header.seq;
        while let Some(event) = events.get(next_event).filter(|e| e.header.seq <= seq) {
            apply(&mut controller, &mut paths, &event.change, &config)
                .map_err(|reason| ReplayError::Config { epoch, reason })?;
            next_event += 1;
        }
        let sensors = run
            .sensors
            .get(&seq)
            .ok_or(ReplayError::MissingSensors { epoch, seq })?;
        let estimate = match recorded.estimate_seq {
            None => None,
            Some(e) => Some(run.estimates.get(&e).ok_or(ReplayError::MissingEstimate {
                epoch,
                seq,
                estimate: e,
            })?),
        };
        let Some(c) = controller.as_mut() else {
            return Err(ReplayError::NoStart { epoch });
        };
        let replayed = c.step(sensors, estimate);
        if !same(&replayed, recorded) {
            return Ok(RunReplay {
                epoch,
                commands: done as u64 + 1,
                first_step: first,
                last_step: seq,
                cut_at_end,
                mismatch: Some(Mismatch {
                    seq,
                    recorded_current_a: recorded.current_a,
                    replayed_current_a: replayed.current_a,
                    recorded_estimate_seq: recorded.estimate_seq,
                    replayed_estimate_seq: replayed.estimate_seq,
                }),
            });
        }
        if done % 4096 == 0 {
            progress(done as u64, total);
        }
    }
    progress(total, total);
    Ok(RunReplay {
        epoch,
        commands: total,
        first_step: first,
        last_step: last,
        cut_at_end,
        mismatch: None,
    })
}

/// The commands of a run from step `from` that can be replayed, and how many were left out at
/// the end. A recorder stopped mid-run can hold Command(k) without Sensors(k): the command came
/// from the controller, the sensors from the plant, and the one was written before the other
/// arrived. Only the end of a file is cut so; the same hole earlier is an error of the replay.
fn replayable_commands(run: &RunRecord, from: u64) -> (Vec<&Command>, u64) {
    let mut commands: Vec<&Command> = run.commands.range(from..).map(|(_, c)| c).collect();
    let sensors_end = run.sensors.keys().next_back().copied();
    let estimates_end = run.estimates.keys().next_back().copied();
    let complete = commands
        .iter()
        .rposition(|c| {
            Some(c.header.seq) <= sensors_end
                && c.estimate_seq.is_none_or(|e| Some(e) <= estimates_end)
        })
        .map_or(0, |i| i + 1);
    let cut_at_end = (commands.len() - complete) as u64;
    commands.truncate(complete);
    (commands, cut_at_end)
}

/// In lockstep every step between the first and the last command was recorded.
fn no_gaps(epoch: u32, commands: &[&Command], first: u64, last: u64) -> Result<(), ReplayError> {
    let missing = (last - first + 1).saturating_sub(commands.len() as u64);
    if missing > 0 {
        return Err(ReplayError::Gaps {
            epoch,
            missing,
            first,
            last,
        });
    }
    Ok(())
}

/// Applies one recorded change, as the controller node did.
fn apply(
    controller: &mut Option<Controller>,
    paths: &mut RecordedPaths,
    change: &ControllerChange,
    config: &Config,
) -> Result<(), String> {
    match *change {
        ControllerChange::Fresh {
            measurement,
            dob,
            kp_per_s2,
            kv_per_s,
            ..
        } => {
            let mut c = Controller::from_config(config, Mode { measurement, dob })
                .map_err(|e| e.to_string())?;
            c.set_gains(kp_per_s2, kv_per_s)
                .map_err(|e| e.to_string())?;
            *controller = Some(c);
        }
        ControllerChange::PathSamples { .. } => paths.take(change),
        ControllerChange::Trajectory(TrajectoryCommand::Path { upload }) => {
            let c = controller.as_mut().ok_or("a trajectory before the start")?;
            let path = paths.path(upload).ok_or_else(|| {
                format!("the samples of path {upload} are not all in the recording (was it recording when the path started?)")
            })?;
            c.set_trajectory(Trajectory::Path(path))
                .map_err(|e| format!("recorded path refused here: {e}"))?;
        }
        ControllerChange::Feed(state) => {
            let c = controller
                .as_mut()
                .ok_or("a feed change before the start")?;
            c.restore_feed(state.into());
        }
        ControllerChange::Trajectory(command) => {
            let c = controller.as_mut().ok_or("a trajectory before the start")?;
            apply_trajectory(
                c,
                &TrajectoryRequest {
                    header: Header::new(0, 0),
                    command,
                },
                &Default::default(),
                None,
                0,
            )
            .map_err(|e| format!("recorded trajectory refused here: {e}"))?;
        }
        ControllerChange::Config(request) => {
            let c = controller
                .as_mut()
                .ok_or("a configuration before the start")?;
            apply_config(c, &request)
                .map_err(|e| format!("recorded configuration refused here: {e}"))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_controller::requests::fresh_change;
    use panto_controller::{Case, Trajectory};
    use panto_protocol::{ControllerEvent, TrajectoryCommand};
    use panto_sim::closed_loop::ClosedLoop;
    use panto_sim::experiment::circle;

    /// A short in-process task-dob circle as a recording would hold it.
    fn recorded_run(steps: u64) -> RunRecord {
        let config = Config::default_config().unwrap();
        let c = circle(&config, 50e-6);
        let mode = Case::TaskDob.mode();
        let mut sim = ClosedLoop::new(&config, mode, Trajectory::Circle(c), 3).unwrap();
        let mut run = RunRecord::default();
        let fresh = Controller::from_config(&config, mode).unwrap();
        for change in [
            fresh_change(&fresh, true, toml::to_string(&config).unwrap()),
            ControllerChange::Trajectory(TrajectoryCommand::Circle(c.into())),
        ] {
            run.events.push(ControllerEvent {
                header: Header::new(0, 0),
                change,
            });
        }
        for k in 0..steps {
            let r = sim.step();
            run.sensors.insert(k, r.sensors);
            run.truth.insert(k, r.truth);
            run.estimates.insert(k, r.estimate);
            run.commands.insert(k, r.command);
        }
        run
    }

    #[test]
    fn an_untouched_run_replays_bit_for_bit() {
        let run = recorded_run(3000);
        let r = replay_run(&run, None, &mut |_, _| {}).unwrap();
        assert!(r.identical(), "{r:?}");
        assert_eq!((r.commands, r.first_step, r.last_step), (3000, 0, 2999));
    }

    #[test]
    fn the_first_differing_step_is_reported() {
        let mut run = recorded_run(3000);
        let c = run.commands.get_mut(&1234).unwrap();
        c.current_a[1] = f64::from_bits(c.current_a[1].to_bits() ^ 1);
        let r = replay_run(&run, None, &mut |_, _| {}).unwrap();
        assert_eq!(r.mismatch.map(|m| m.seq), Some(1234));
        assert_eq!(r.commands, 1235);
        // Replayed against another configuration (a PSD scale 0.1 % off), the commands differ.
        let mut other = Config::default_config().unwrap();
        other.sensors.psd_resolution_m *= 1.001;
        let run = recorded_run(3000);
        let r = replay_run(&run, Some(&other), &mut |_, _| {}).unwrap();
        assert!(r.mismatch.is_some());
    }

    #[test]
    fn commands_past_the_last_recorded_inputs_are_cut_holes_before_them_are_not() {
        // Stopped while the last two Sensors and one estimate were on the way.
        let mut run = recorded_run(500);
        run.sensors.remove(&499);
        run.sensors.remove(&498);
        let r = replay_run(&run, None, &mut |_, _| {}).unwrap();
        assert!(r.identical(), "{r:?}");
        assert_eq!((r.commands, r.last_step, r.cut_at_end), (498, 497, 2));
        // The observer's last two estimates on the way: Command(499) used Estimate(498).
        let mut run = recorded_run(500);
        assert_eq!(run.commands[&499].estimate_seq, Some(498));
        run.estimates.remove(&499);
        run.estimates.remove(&498);
        let r = replay_run(&run, None, &mut |_, _| {}).unwrap();
        assert!(r.identical(), "{r:?}");
        assert_eq!((r.commands, r.cut_at_end), (499, 1));
        // The same hole before the end is an error.
        let mut run = recorded_run(500);
        run.sensors.remove(&300);
        let err = replay_run(&run, None, &mut |_, _| {}).unwrap_err();
        assert!(
            matches!(err, ReplayError::MissingSensors { seq: 300, .. }),
            "{err}"
        );
    }

    #[test]
    fn missing_pieces_are_named() {
        let mut run = recorded_run(500);
        run.commands.remove(&200);
        let err = replay_run(&run, None, &mut |_, _| {}).unwrap_err();
        assert!(matches!(err, ReplayError::Gaps { missing: 1, .. }), "{err}");
        let mut run = recorded_run(500);
        run.estimates.remove(&99);
        let err = replay_run(&run, None, &mut |_, _| {}).unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::MissingEstimate {
                    seq: 100,
                    estimate: 99,
                    ..
                }
            ),
            "{err}"
        );
        let mut run = recorded_run(500);
        run.events.remove(0);
        let err = replay_run(&run, None, &mut |_, _| {}).unwrap_err();
        assert!(matches!(err, ReplayError::NoStart { .. }), "{err}");
    }

    /// A path run as a recording holds it: its samples in parts, the trajectory that starts
    /// it, a pause's feed; replayed bit for bit, and the derived reference is the controller's.
    #[test]
    fn a_recorded_path_with_a_pause_replays_bit_for_bit_and_is_tracked() {
        use panto_controller::FeedChange;
        let config = Config::default_config().unwrap();
        let c = nalgebra::Vector2::new(0.015, 0.065);
        let robot = panto_path::Robot::from_config(&config);
        let path = std::sync::Arc::new(
            panto_path::time(
                &robot,
                &panto_path::shapes::point_to_point(c + nalgebra::Vector2::new(0.002, 0.0)),
                c,
            )
            .unwrap(),
        );
        let mode = Case::TaskDob.mode();
        let mut sim = ClosedLoop::new(
            &config,
            mode,
            Trajectory::Path(std::sync::Arc::clone(&path)),
            3,
        )
        .unwrap();
        let mut run = RunRecord::default();
        let fresh = Controller::from_config(&config, mode).unwrap();
        let event = |seq: u64, change| ControllerEvent {
            header: Header::new(seq, 0),
            change,
        };
        run.events.push(event(
            0,
            fresh_change(&fresh, true, toml::to_string(&config).unwrap()),
        ));
        let total = path.points.len() as u32;
        for (i, part) in path.points.chunks(100).enumerate() {
            run.events.push(event(
                0,
                ControllerChange::PathSamples {
                    upload: 4,
                    period_s: path.period_s,
                    total,
                    offset: 100 * i as u32,
                    points: part.to_vec(),
                },
            ));
        }
        run.events.push(event(
            0,
            ControllerChange::Trajectory(TrajectoryCommand::Path { upload: 4 }),
        ));
        let pause_at = 1500;
        let mut references = Vec::new();
        for k in 0..6000 {
            if k == pause_at {
                sim.controller.change_feed(k, FeedChange::Pause).unwrap();
                let clock = sim.controller.feed().unwrap();
                run.events
                    .push(event(k, ControllerChange::Feed(clock.into())));
            }
            let r = sim.step();
            references.push(sim.controller.position_m(k).unwrap());
            run.sensors.insert(k, r.sensors);
            run.truth.insert(k, r.truth);
            run.estimates.insert(k, r.estimate);
            run.commands.insert(k, r.command);
        }
        let r = replay_run(&run, None, &mut |_, _| {}).unwrap();
        assert!(r.identical(), "{r:?}");
        assert_eq!(r.commands, 6000);
        let mut tracker = crate::derived::Tracker::new(None);
        let mut next = 0;
        for (k, reference) in references.iter().enumerate() {
            while let Some(e) = run.events.get(next).filter(|e| e.header.seq <= k as u64) {
                tracker.event(e);
                next += 1;
            }
            let derived = tracker.reference(&Header::new(k as u64, 0)).unwrap();
            assert_eq!(derived, *reference, "step {k}");
        }
        // Without all of its samples the path does not replay, and says why.
        let mut cut = run.clone();
        cut.events.remove(2);
        let err = replay_run(&cut, None, &mut |_, _| {}).unwrap_err();
        assert!(
            err.to_string().contains("not all in the recording"),
            "{err}"
        );
    }
}
