//! `pantograph`: the supervisor command line. Parses arguments, loads the configuration and
//! calls the library; every error is one line on stderr and a non-zero exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use panto_controller::Case;
use panto_model::units::{parse_frequency_hz, parse_length_m};
use panto_model::Config;
use panto_supervisor::experiment::{run_experiment, CircleSpec, DEFAULT_CIRCLES};
use panto_supervisor::{report, tolerance};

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
        Command::Experiment {
            common,
            cases,
            circles,
            turns,
        } => {
            let mut config = load_config(&common)?;
            if let Some(turns) = turns {
                config.trajectory.turns = turns;
                config.validate().context("--turns")?;
            }
            let cases: Vec<Case> = cases.into_iter().map(|c| c.0).collect();
            let results = run_experiment(&config, &cases, &circles, common.seed)?;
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
            let report = tolerance::run(&config, &options, &|_| {})?;
            if common.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report::tolerance_table(&report));
            }
        }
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
