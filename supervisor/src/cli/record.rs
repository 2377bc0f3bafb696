//! `pantograph record`: every stream of a robot into an MCAP file.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use panto_model::units::parse_time_s;
use panto_protocol::{keys, Node};
use panto_runtime::process::wait_until;
use panto_supervisor::recorder::Recorder;
use panto_supervisor::supervise::Supervisor;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// The recording to write (.mcap).
    file: PathBuf,
    /// Stop after this long, e.g. 5s (default: at Ctrl-C).
    #[arg(long, value_parser = parse_time_s)]
    duration: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let client = args.bus.client()?;
    // Signals from now on: a Ctrl-C while the recorder starts is not lost.
    let mut supervisor = Supervisor::new().context("waiting on signals")?;
    let recorder = Recorder::start(&client.bus, &client.robot, &args.file)?;
    // Ready, and saying so, only once the subscription is in place where the nodes publish:
    // a query to each alive node follows the declaration over the same links, so its reply
    // means that node routes its samples here. With a plant alive, also once its current
    // sample is in (it publishes every step, and a waiting lockstep plant republishes every
    // 200 ms): the sample the next step answers is then in the file. A script may start a
    // run right after the line.
    let alive = client.alive().unwrap_or_default();
    for &node in &alive {
        let _ = client.stats(node);
    }
    if alive.contains(&Node::Plant) {
        let within = 5 * panto_plant_sim::REPUBLISH;
        if wait_until(within, || recorder.has_sensors().then_some(())).is_none() {
            tracing::warn!("no sensor sample within {within:?}: the plant is alive but silent");
        }
    }
    eprintln!(
        "recording {} into {}{}",
        keys::all(&client.robot),
        args.file.display(),
        match args.duration {
            Some(d) => format!(" for {d} s"),
            None => ", Ctrl-C to stop".into(),
        }
    );
    supervisor.wait_stop(args.duration.map(Duration::from_secs_f64));
    let summary = recorder.stop()?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    println!(
        "{:<36} {:>9} {:>6} {:>6} {:>8}",
        "key", "messages", "gaps", "late", "repeats"
    );
    for (key, c) in &summary.streams {
        println!(
            "{key:<36} {:>9} {:>6} {:>6} {:>8}",
            c.messages, c.gaps, c.late, c.repeats
        );
    }
    println!(
        "{}: {} messages, {} sequence gaps, {} dropped by the recorder, {} malformed",
        args.file.display(),
        summary.messages(),
        summary.gaps(),
        summary.dropped,
        summary.malformed
    );
    if summary.messages() == 0 {
        eprintln!(
            "warning: nothing was published on {} while recording",
            keys::all(&client.robot)
        );
    }
    Ok(())
}
