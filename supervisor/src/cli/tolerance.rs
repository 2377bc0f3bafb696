//! `pantograph tolerance`: Monte Carlo over random link-length errors, joint vs task
//! measurement, on every core.

use anyhow::{bail, Context, Result};
use panto_controller::Case;
use panto_model::units::parse_length_m;
use panto_recording::output;
use panto_sim::experiment::CircleSpec;
use panto_sim::{report, tolerance};

use super::{parse_case, parse_circle, CaseArg, Common};

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn run(args: Args) -> Result<()> {
    let Args {
        common,
        samples,
        tolerance,
        circle,
        turns,
        cases,
        threads,
    } = args;
    let mut config = common.config()?;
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
    Ok(())
}
