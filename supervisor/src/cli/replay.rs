//! `pantograph replay`: a recording's Sensors and Estimates fed to a controller in-process,
//! its Commands compared bit for bit with the recorded ones.

use std::path::PathBuf;

use anyhow::{bail, Result};
use panto_recording::recording::Recording;
use panto_recording::{output, replay};

use super::load_config_file;

#[derive(clap::Args)]
pub struct Args {
    /// The recording (.mcap).
    file: PathBuf,
    /// Replay against this configuration (TOML) instead of the one the controller
    /// announced in the recording (to see what a change would have commanded).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let config = args
        .config
        .map(|path| load_config_file(Some(&path)))
        .transpose()?;
    let (file, config, json) = (args.file.as_path(), config.as_ref(), args.json);
    let recording = Recording::open(file)?;
    let runs = recording.runs();
    let mut reports = Vec::new();
    let mut errors = Vec::new();
    // A run with no command in the file (the tail of one that ended before recording) has
    // nothing to compare.
    for run in runs.iter().filter(|r| !r.commands.is_empty()) {
        let bar = output::progress_bar(run.commands.len() as u64, "replay");
        let mut progress = |done: u64, _| bar.set_position(done);
        match replay::replay_run(run, config, &mut progress) {
            Ok(r) => reports.push(r),
            Err(e) => errors.push(e.to_string()),
        }
        bar.finish_and_clear();
    }
    if json {
        println!(
            "{}",
            serde_json::json!({ "runs": reports, "not_replayed": errors, "malformed": recording.malformed })
        );
    } else {
        for r in &reports {
            match &r.mismatch {
                None => println!(
                    "run {}: {} commands, steps {}..={}: identical bit for bit{}",
                    r.epoch,
                    r.commands,
                    r.first_step,
                    r.last_step,
                    match r.cut_at_end {
                        0 => String::new(),
                        n => format!(
                            " ({n} at the end left out: their inputs were still on the way \
                             when the recording stopped)"
                        ),
                    }
                ),
                Some(m) => println!(
                    "run {}: first difference at step {}: recorded {:?} A (estimate {:?}), replayed {:?} A (estimate {:?})",
                    r.epoch,
                    m.seq,
                    m.recorded_current_a,
                    m.recorded_estimate_seq,
                    m.replayed_current_a,
                    m.replayed_estimate_seq
                ),
            }
        }
        for e in &errors {
            println!("{e}");
        }
    }
    if reports.is_empty() {
        bail!("{}: no run could be replayed", file.display());
    }
    if reports.iter().any(|r| !r.identical()) {
        bail!("{}: the replay differs from the recording", file.display());
    }
    Ok(())
}
