//! The recorder's cost per sample, for instruction counts: one robot's four streams of a
//! simulated circle (and the controller's two events) written into a recording in memory.
//!
//! ```text
//! cargo build --profile ci -p panto-recording --example record_cost
//! valgrind --tool=callgrind --toggle-collect='*record_cost*write_all*' \
//!     target/ci/examples/record_cost
//! ```
//! The instructions collected, over the samples written (four per step, printed), are the
//! recorder's per sample; the simulation that makes them (the experiment's d100um circle,
//! task DOB) is not counted.

use std::io::Cursor;

use panto_controller::requests::fresh_change;
use panto_controller::{Case, Controller};
use panto_model::Config;
use panto_protocol::{ControllerChange, ControllerEvent, Header, TrajectoryCommand};
use panto_recording::recording::{RecordingWriter, Stream};
use panto_sim::closed_loop::StepRecord;
use panto_sim::experiment::{circle, run_case_with, CircleSpec};

fn main() -> anyhow::Result<()> {
    let config = Config::default_config()?;
    let spec: CircleSpec = "d100um".parse().map_err(anyhow::Error::msg)?;
    let circle = circle(&config, spec.radius_m);
    let fresh = Controller::from_config(&config, Case::TaskDob.mode())?;
    let events: Vec<ControllerEvent> = [
        fresh_change(&fresh, true, toml::to_string(&config)?),
        ControllerChange::Trajectory(TrajectoryCommand::Circle(circle.into())),
    ]
    .into_iter()
    .map(|change| ControllerEvent {
        header: Header::new(0, 0),
        change,
    })
    .collect();
    let mut records = Vec::new();
    run_case_with(&config, Case::TaskDob, &spec, 1, |r| records.push(*r))?;
    let messages = write_all(&events, &records)?;
    println!(
        "{messages} messages recorded: {} samples of {} steps, and {} events",
        4 * records.len(),
        records.len(),
        events.len()
    );
    Ok(())
}

#[inline(never)]
fn write_all(events: &[ControllerEvent], records: &[StepRecord]) -> anyhow::Result<usize> {
    let mut writer = RecordingWriter::new(Cursor::new(Vec::new()), "memory".into())?;
    for event in events {
        writer.write_message(Stream::Event, "r0", event, 0)?;
    }
    for r in records {
        let at = r.sensors.header.stamp_ns;
        writer.write_message(Stream::Sensors, "r0", &r.sensors, at)?;
        writer.write_message(Stream::Truth, "r0", &r.truth, at)?;
        writer.write_message(Stream::Estimate, "r0", &r.estimate, at)?;
        writer.write_message(Stream::Command, "r0", &r.command, at)?;
    }
    Ok(writer.finish()?.messages() as usize)
}
