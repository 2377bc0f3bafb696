//! What `experiment` and `demo` leave in their output folder: one recording and one figure per
//! case, and the paper's Fig. 8 / Fig. 9 comparison (joint vs task measurement) side by side.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use panto_controller::requests::fresh_change;
use panto_controller::{Case, Controller};
use panto_model::Config;
use panto_protocol::{ControllerChange, ControllerEvent, Header, TrajectoryCommand};

use crate::plot::{draw, trace_of_run, Trace, TraceBuilder};
use crate::recording::{Recording, RecordingWriter, Stream, TruthChannel};
use panto_sim::experiment::{circle, run_case_with, CaseResult, CircleSpec};

/// Pixels of a one-case figure, and of the two-column comparison.
pub const CASE_FIGURE: (u32, u32) = (900, 1200);
pub const COMPARISON_FIGURE: (u32, u32) = (1600, 1200);

/// The robot id in-process recordings are written under.
const ROBOT: &str = "r0";

/// A progress bar on stderr for `len` units; hidden when stderr is not a terminal.
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {percent:>3}% {elapsed} {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_string());
    bar
}

/// File stem of a case's outputs, e.g. `d100um-task-dob`.
pub fn stem(spec: &CircleSpec, case: Case) -> String {
    format!("{}-{}", spec.name, case.name())
}

/// One case in-process, recorded to `<dir>/<stem>.mcap` with the channels `truth_channels`
/// draw, and its trace.
pub fn record_case(
    config: &Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
    dir: &Path,
    truth_channels: &[fn() -> Box<dyn TruthChannel>],
) -> Result<(CaseResult, Trace, PathBuf)> {
    let path = dir.join(format!("{}.mcap", stem(spec, case)));
    let mut writer = truth_channels
        .iter()
        .fold(RecordingWriter::create(&path)?, |w, make| {
            w.with_truth_channel(*make)
        });
    let circle = circle(config, spec.radius_m);
    let mode = case.mode();
    let label = format!("{} circle", spec.name);
    let mut builder = TraceBuilder::new(config, circle, mode, &label);
    let bar = progress_bar(builder.steps(), case.name());
    // The controller's start and circle, as the controller node announces them.
    let fresh = Controller::from_config(config, mode)?;
    let changes = [
        fresh_change(&fresh, true, toml::to_string(config)?),
        ControllerChange::Trajectory(TrajectoryCommand::Circle(circle.into())),
    ];
    for change in changes {
        let event = ControllerEvent {
            header: Header::new(0, 0),
            change,
        };
        writer.write_message(Stream::Event, ROBOT, &event, 0)?;
    }
    let delay = u64::from(config.control.estimate_delay_steps);
    let mut recent = std::collections::VecDeque::with_capacity(delay as usize + 1);
    let mut failed = None;
    let result = run_case_with(config, case, spec, seed, |r| {
        if failed.is_some() {
            return;
        }
        let k = r.sensors.header.seq;
        let at = r.sensors.header.stamp_ns;
        recent.push_back(r.estimate);
        let used = if recent.len() > delay as usize {
            recent.pop_front()
        } else {
            None
        };
        builder.push(k, &r.truth, Some(&r.sensors), used.as_ref());
        let written = writer
            .write_message(Stream::Sensors, ROBOT, &r.sensors, at)
            .and_then(|()| writer.write_message(Stream::Truth, ROBOT, &r.truth, at))
            .and_then(|()| writer.write_message(Stream::Estimate, ROBOT, &r.estimate, at))
            .and_then(|()| writer.write_message(Stream::Command, ROBOT, &r.command, at));
        if let Err(e) = written {
            failed = Some(e);
        }
        if k % 2048 == 0 {
            bar.set_position(k);
        }
    })?;
    bar.finish_and_clear();
    if let Some(e) = failed {
        return Err(e.into());
    }
    writer.finish()?;
    Ok((result, builder.finish(), path))
}

/// The trace of the last circle or path in a recording (`config`: None for the recorded one).
pub fn trace_of_recording(path: &Path, config: Option<&Config>) -> Result<Trace> {
    let recording = Recording::open(path)?;
    let runs = recording.runs();
    let mut last_error = None;
    for run in runs.iter().rev() {
        match trace_of_run(run, config) {
            Ok(trace) => return Ok(trace),
            Err(e) => last_error = Some(e),
        }
    }
    match last_error {
        Some(e) => Err(e).with_context(|| path.display().to_string()),
        None => anyhow::bail!("{}: no run in the recording", path.display()),
    }
}

/// One figure per case, and the joint-vs-task comparison (the DOB cases if both ran, else the
/// PD cases): the paths written.
pub fn write_figures(dir: &Path, prefix: &str, traces: &[(Case, Trace)]) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (case, trace) in traces {
        let path = dir.join(format!("{prefix}-{}.png", case.name()));
        draw(&[trace], &path, CASE_FIGURE)?;
        written.push(path);
    }
    let find = |c: Case| traces.iter().find(|(case, _)| *case == c).map(|(_, t)| t);
    let pair = match (find(Case::JointDob), find(Case::TaskDob)) {
        (Some(j), Some(t)) => Some((j, t)),
        _ => find(Case::JointPd).zip(find(Case::TaskPd)),
    };
    if let Some((joint, task)) = pair {
        let path = dir.join(format!("{prefix}-joint-vs-task.png"));
        draw(&[joint, task], &path, COMPARISON_FIGURE)?;
        written.push(path);
    }
    Ok(written)
}

/// Creates the output folder.
pub fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("--out {}", dir.display()))
}
