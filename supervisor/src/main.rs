//! `pantograph`: the supervisor command line. Parses arguments, loads the configuration and
//! calls the library; every error is one line on stderr and a non-zero exit code.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use panto_controller::Case;
use panto_model::units::{parse_frequency_hz, parse_length_m};
use panto_model::Config;
use panto_supervisor::experiment::{run_case_with, CaseResult, CircleSpec, DEFAULT_CIRCLES};
use panto_supervisor::recording::Recording;
use panto_supervisor::{output, plot, replay, report, tolerance};

mod remote;

/// Task-space motion control of a five-bar pantograph with kinematic and dynamic uncertainty.
#[derive(Parser)]
#[command(name = "pantograph", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct Common {
    /// Robot and control configuration (TOML); default: the embedded deploy/robot.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Control rate, e.g. 10kHz or 1000Hz (overrides control.rate_hz).
    #[arg(long, value_parser = parse_frequency_hz)]
    rate: Option<f64>,
    /// Seed of the sensor noise (and of the Monte Carlo draws).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Start the nodes on loopback, run the paper's four cases across processes, print the
    /// table, shut down. Run this first.
    Demo(remote::DemoArgs),
    /// Start plant-sim, observer and controller locally and keep them running (or, with
    /// --manifest and --host, this host's nodes of a multi-machine deployment).
    Up(remote::UpArgs),
    /// Command a circle (refused with a reason if it leaves the workspace or nears a singularity).
    Circle(remote::CircleArgs),
    /// Hold the end effector at a point.
    Hold(remote::HoldArgs),
    /// Stop: zero current (in lockstep the simulation pauses).
    Stop(remote::BusArgs),
    /// Measurement mode: joint (encoders) or task (PSD).
    Mode(remote::ModeArgs),
    /// Disturbance observer compensation on or off.
    Dob(remote::DobArgs),
    /// Which nodes are alive, their step rate, latency, overruns and decode errors.
    Status(remote::StatusArgs),
    /// The observer's live disturbance estimate.
    Estimate(remote::EstimateArgs),
    /// Record every stream of a robot into an MCAP file (Foxglove, the mcap tools), until
    /// --duration or Ctrl-C.
    Record(remote::RecordArgs),
    /// Feed a recording's Sensors and Estimates to a controller in-process and check that it
    /// gives the recorded Commands bit for bit.
    Replay {
        /// The recording (.mcap).
        file: PathBuf,
        /// Replay against this configuration (TOML) instead of the one the controller
        /// announced in the recording (to see what a change would have commanded).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Draw a recording's last circle: reference vs actual path (µm around the centre), error,
    /// torques and disturbance estimate.
    Plot {
        /// The recording (.mcap).
        file: PathBuf,
        /// The figure: .png or .svg.
        #[arg(short, long, value_name = "FIG")]
        output: PathBuf,
        /// Size in pixels, WIDTHxHEIGHT.
        #[arg(long, default_value = "900x1200", value_parser = parse_size)]
        size: (u32, u32),
        /// Configuration of the run (PSD resolution, rate); default: the recorded one.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Measure the loop against Zenoh's own round trip, in one run: the floor (ping-pong),
    /// lockstep across processes, realtime rates, the in-process loop, 1-8 robots.
    Bench(remote::BenchArgs),
    /// One end of the bench's ping-pong (started by `bench`).
    #[command(hide = true)]
    BenchPeer(remote::BenchPeerArgs),
    /// Run the paper's four cases in-process on its circles and print the error table.
    Experiment {
        #[command(flatten)]
        common: Common,
        /// Cases to run, comma-separated: joint-pd, joint-dob, task-pd, task-dob.
        #[arg(long, value_delimiter = ',', value_parser = parse_case, default_values_t = Case::ALL.map(CaseArg))]
        cases: Vec<CaseArg>,
        /// Circles, comma-separated: d<diameter> or r<radius>, e.g. d100um,r50um.
        #[arg(long, value_delimiter = ',', value_parser = parse_circle, default_values = DEFAULT_CIRCLES)]
        circles: Vec<CircleSpec>,
        /// Turns per circle (overrides trajectory.turns; scored after the first period).
        #[arg(long)]
        turns: Option<f64>,
        /// Folder for one recording and one figure per case, and the joint-vs-task figure.
        #[arg(long, default_value = "out", value_name = "DIR")]
        out: PathBuf,
        /// Only the table: no recordings or figures.
        #[arg(long)]
        no_out: bool,
    },
    /// Monte Carlo over random link-length errors: joint vs task measurement.
    Tolerance {
        #[command(flatten)]
        common: Common,
        /// Number of random robots.
        #[arg(long, default_value_t = 50)]
        samples: usize,
        /// Each link-length error is uniform in ±this, e.g. 0.2mm.
        #[arg(long, default_value = "0.2mm", value_parser = parse_length_m)]
        tolerance: f64,
        /// Circle to track.
        #[arg(long, default_value = "d100um", value_parser = parse_circle)]
        circle: CircleSpec,
        /// Turns per run (overrides trajectory.turns; scored after the first period).
        #[arg(long, default_value_t = 1.5)]
        turns: f64,
        /// Cases to compare.
        #[arg(long, value_delimiter = ',', value_parser = parse_case, default_values_t = [CaseArg(Case::JointDob), CaseArg(Case::TaskDob)])]
        cases: Vec<CaseArg>,
        /// Worker threads (0: every core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
}

#[derive(Debug, Clone, Copy)]
pub struct CaseArg(pub Case);

impl std::fmt::Display for CaseArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0.name())
    }
}

pub fn parse_case(s: &str) -> Result<CaseArg, String> {
    Case::from_name(s).map(CaseArg).ok_or_else(|| {
        let names: Vec<_> = Case::ALL.iter().map(|c| c.name()).collect();
        format!("unknown case {s:?}; one of {}", names.join(", "))
    })
}

pub fn parse_circle(s: &str) -> Result<CircleSpec, String> {
    s.parse()
}

/// `WIDTHxHEIGHT` in pixels, e.g. 1200x900.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("size {s:?}: expected WIDTHxHEIGHT in pixels, e.g. 1200x900");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if !(64..=10_000).contains(&w) || !(64..=10_000).contains(&h) {
        return Err(format!("size {s:?}: each side must be 64 to 10000 pixels"));
    }
    Ok((w, h))
}

fn load_config(common: &Common) -> Result<Config> {
    let mut config = remote::load_config_file(common.config.as_deref())?;
    if let Some(rate) = common.rate {
        config.control.rate_hz = rate;
        config.validate().context("--rate")?;
    }
    Ok(config)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo(args) => remote::demo(args)?,
        Command::Up(args) => remote::up(args)?,
        Command::Circle(args) => remote::circle(args)?,
        Command::Hold(args) => remote::hold(args)?,
        Command::Stop(args) => remote::stop(args)?,
        Command::Mode(args) => remote::mode(args)?,
        Command::Dob(args) => remote::dob(args)?,
        Command::Status(args) => remote::status(args)?,
        Command::Estimate(args) => remote::estimate(args)?,
        Command::Record(args) => remote::record(args)?,
        Command::Bench(args) => remote::bench(args)?,
        Command::BenchPeer(args) => remote::bench_peer(args)?,
        Command::Replay { file, config, json } => {
            let config = config
                .map(|path| remote::load_config_file(Some(&path)))
                .transpose()?;
            replay(&file, config.as_ref(), json)?;
        }
        Command::Plot {
            file,
            output,
            size,
            config,
        } => {
            let config = config
                .map(|path| remote::load_config_file(Some(&path)))
                .transpose()?;
            let trace = output::trace_of_recording(&file, config.as_ref())?;
            plot::draw(&[&trace], &output, size)?;
            println!("{}: {}", output.display(), trace.title);
        }
        Command::Experiment {
            common,
            cases,
            circles,
            turns,
            out,
            no_out,
        } => {
            let mut config = load_config(&common)?;
            if let Some(turns) = turns {
                config.trajectory.turns = turns;
                config.validate().context("--turns")?;
            }
            let cases: Vec<Case> = cases.into_iter().map(|c| c.0).collect();
            let (results, written) = if no_out {
                (
                    experiment_table_only(&config, &cases, &circles, common.seed)?,
                    vec![],
                )
            } else {
                experiment_with_outputs(&config, &cases, &circles, common.seed, &out)?
            };
            if common.json {
                println!("{}", serde_json::json!({ "cases": results }));
            } else {
                println!(
                    "Pantograph experiment (in-process): {}",
                    report::describe_conditions(&config, common.seed)
                );
                println!(
                    "Errors vs ground truth after the first period; shape = offset removed.\n"
                );
                print!("{}", report::experiment_table(&results));
                print!("\n{}", report::case_legend(&cases));
                if !written.is_empty() {
                    println!("\nWritten to {}:", out.display());
                    for path in &written {
                        println!("  {}", path.display());
                    }
                }
            }
        }
        Command::Tolerance {
            common,
            samples,
            tolerance,
            circle,
            turns,
            cases,
            threads,
        } => {
            let mut config = load_config(&common)?;
            if !(turns.is_finite() && turns > 0.0) {
                bail!("--turns: must be > 0, got {turns}");
            }
            config.trajectory.turns = turns;
            config.validate().context("--turns")?;
            if !(tolerance.is_finite() && tolerance >= 0.0) {
                bail!("--tolerance: must be >= 0");
            }
            let options = tolerance::ToleranceOptions {
                samples,
                tolerance_m: tolerance,
                seed: common.seed,
                circle,
                cases: cases.into_iter().map(|c| c.0).collect(),
                threads,
            };
            let bar = output::progress_bar(samples as u64, "robots");
            let report = tolerance::run(&config, &options, &|done| bar.set_position(done as u64))?;
            bar.finish_and_clear();
            if common.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report::tolerance_table(&report));
            }
        }
    }
    Ok(())
}

/// The experiment without outputs, with a progress bar per case.
fn experiment_table_only(
    config: &Config,
    cases: &[Case],
    circles: &[CircleSpec],
    seed: u64,
) -> Result<Vec<CaseResult>> {
    let mut results = Vec::new();
    for spec in circles {
        for &case in cases {
            let steps = panto_supervisor::experiment::circle(config, spec.radius_m).duration_s()
                * config.control.rate_hz;
            let bar = output::progress_bar(steps.round() as u64, case.name());
            let result = run_case_with(config, case, spec, seed, |r| {
                let k = r.sensors.header.seq;
                if k % 4096 == 0 {
                    bar.set_position(k);
                }
            })?;
            bar.finish_and_clear();
            results.push(result);
        }
    }
    Ok(results)
}

/// The experiment, each case recorded, and the figures.
fn experiment_with_outputs(
    config: &Config,
    cases: &[Case],
    circles: &[CircleSpec],
    seed: u64,
    out: &Path,
) -> Result<(Vec<CaseResult>, Vec<PathBuf>)> {
    output::create_dir(out)?;
    let mut results = Vec::new();
    let mut written = Vec::new();
    for spec in circles {
        let mut traces = Vec::new();
        for &case in cases {
            let (result, trace, recording) = output::record_case(config, case, spec, seed, out)?;
            results.push(result);
            written.push(recording);
            traces.push((case, trace));
        }
        written.extend(output::write_figures(out, &spec.name, &traces)?);
    }
    Ok((results, written))
}

fn replay(file: &Path, config: Option<&Config>, json: bool) -> Result<()> {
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

fn main() -> ExitCode {
    panto_bus::node::init_tracing();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
