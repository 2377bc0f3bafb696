//! `pantograph experiment`: the paper's four cases in-process on its circles, the error table,
//! and (unless `--no-out`) a recording and a figure per case.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use panto_controller::Case;
use panto_model::Config;
use panto_plant_sim::Integrator;
use panto_recording::output;
use panto_recording::plot::TraceBuilder;
use panto_sim::experiment::{run_case_on, CaseResult, CircleSpec, DEFAULT_CIRCLES};
use panto_sim::{paths, report};
use panto_supervisor::view::scene::RecordedScene;

use super::{parse_case, parse_circle, CaseArg, Common};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Cases to run, comma-separated: joint-pd, joint-dob, task-pd, task-dob.
    #[arg(long, value_delimiter = ',', value_parser = parse_case, default_values_t = Case::ALL.map(CaseArg))]
    cases: Vec<CaseArg>,
    /// Circles, comma-separated: d<diameter> or r<radius>, e.g. d100um,r50um.
    #[arg(long, value_delimiter = ',', value_parser = parse_circle, default_values = DEFAULT_CIRCLES)]
    circles: Vec<CircleSpec>,
    /// Run these path files (G-code or CSV waypoints, comma-separated) instead of the circles:
    /// each from rest at the work point (an approach move first), scored on its feed moves
    /// with its rapids beside; a figure per path and case in --out (no recordings).
    #[arg(long, value_delimiter = ',', value_name = "FILE")]
    paths: Vec<PathBuf>,
    /// Turns per circle (overrides trajectory.turns; scored after the first period).
    #[arg(long)]
    turns: Option<f64>,
    /// Folder for one recording and one figure per case, and the joint-vs-task figure.
    #[arg(long, default_value = "out", value_name = "DIR")]
    out: PathBuf,
    /// Only the table: no recordings or figures.
    #[arg(long)]
    no_out: bool,
    /// Integrate the truth in its textbook form (sin_cos and a matrix inverse at every RK4
    /// stage), the reference the shipped form is measured against (`pantograph bench`): the
    /// same table to its printed digits. With --no-out.
    #[arg(long, requires = "no_out")]
    textbook_truth: bool,
}

pub fn run(args: Args) -> Result<()> {
    let Args {
        common,
        cases,
        circles,
        turns,
        out,
        no_out,
        textbook_truth,
        paths,
    } = args;
    let mut config = common.config()?;
    if !paths.is_empty() {
        let cases: Vec<Case> = cases.into_iter().map(|c| c.0).collect();
        let out = (!no_out).then_some(out.as_path());
        return run_paths(&config, &cases, &paths, common.seed, common.json, out);
    }
    if let Some(turns) = turns {
        config.trajectory.turns = turns;
        config.validate().context("--turns")?;
    }
    let cases: Vec<Case> = cases.into_iter().map(|c| c.0).collect();
    let (results, written) = if no_out {
        (
            experiment_table_only(
                &config,
                &cases,
                &circles,
                common.seed,
                if textbook_truth {
                    Integrator::Textbook
                } else {
                    Integrator::Fast
                },
            )?,
            vec![],
        )
    } else {
        experiment_with_outputs(&config, &cases, &circles, common.seed, &out)?
    };
    if common.json {
        println!("{}", serde_json::json!({ "cases": results }));
        return Ok(());
    }
    println!(
        "Pantograph experiment (in-process): {}",
        report::describe_conditions(&config, common.seed)
    );
    println!("Errors vs ground truth after the first period; shape = offset removed.\n");
    print!("{}", report::experiment_table(&results));
    print!("\n{}", report::case_legend(&cases));
    if !written.is_empty() {
        println!("\nWritten to {}:", out.display());
        for path in &written {
            println!("  {}", path.display());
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
    integrator: Integrator,
) -> Result<Vec<CaseResult>> {
    let mut results = Vec::new();
    for spec in circles {
        for &case in cases {
            let steps = panto_sim::experiment::circle(config, spec.radius_m).duration_s()
                * config.control.rate_hz;
            let bar = output::progress_bar(steps.round() as u64, case.name());
            let result = run_case_on(config, case, spec, seed, integrator, |r| {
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
            let (result, trace, recording) =
                output::record_case(config, case, spec, seed, out, &[RecordedScene::boxed])?;
            results.push(result);
            written.push(recording);
            traces.push((case, trace));
        }
        written.extend(output::write_figures(out, &spec.name, &traces)?);
    }
    Ok((results, written))
}

/// `--paths`: each file timed from the work point (after the settling hold) and run in-process
/// for each case.
fn run_paths(
    config: &Config,
    cases: &[Case],
    files: &[PathBuf],
    seed: u64,
    json: bool,
    out: Option<&Path>,
) -> Result<()> {
    let from = nalgebra::Vector2::from(config.trajectory.center_m);
    let options = panto_path::ReadOptions {
        tolerance_m: config.limits.blend_tolerance_m,
        ignore_tool_words: false,
    };
    let mut results = Vec::new();
    for file in files {
        let name = file.display().to_string();
        let program = paths::read(file, &options, from).map_err(anyhow::Error::msg)?;
        let timed = std::sync::Arc::new(
            paths::settled(config, program, from).with_context(|| name.clone())?,
        );
        let mut traces = Vec::new();
        for &case in cases {
            let start = timed.points.first().map_or(from.into(), |p| p.position_m);
            let label = format!("{}", file.display());
            let mut builder = TraceBuilder::for_path(config, start, case.mode(), &label);
            let ts = config.control.period_s();
            let result =
                paths::run_path_with(config, case, &name, &timed, seed, |r, reference| {
                    if out.is_some() {
                        let k = r.truth.header.seq;
                        let rapid = timed.point_at(k as f64 * ts).is_some_and(|p| p.rapid);
                        builder.push_along(
                            k,
                            reference,
                            rapid,
                            &r.truth,
                            Some(&r.sensors),
                            Some(&r.estimate),
                        );
                    }
                })?;
            results.push(result);
            traces.push((case, builder.finish()));
        }
        if let Some(dir) = out {
            output::create_dir(dir)?;
            let stem = file
                .file_stem()
                .map_or("path".into(), |s| s.to_string_lossy().into_owned());
            for written in output::write_figures(dir, &stem, &traces)? {
                eprintln!("wrote {}", written.display());
            }
        }
    }
    if json {
        println!("{}", serde_json::json!({ "paths": results }));
        return Ok(());
    }
    println!(
        "Pantograph experiment on paths (in-process): {}",
        report::describe_conditions(config, seed)
    );
    println!("Errors vs ground truth along the feed moves; rapids (and the approach) beside.\n");
    print!("{}", paths_table(&results));
    print!("\n{}", report::case_legend(cases));
    Ok(())
}

/// The error along each path, one row per path and case.
pub fn paths_table(results: &[paths::PathResult]) -> String {
    let mut out = format!(
        "{:<28} {:<10} {:>10} {:>10} {:>11} {:>9}\n",
        "path", "case", "RMS [µm]", "max [µm]", "rapid [µm]", "time [s]"
    );
    for r in results {
        let rapid = r
            .rapid
            .as_ref()
            .map_or("-".to_string(), |e| format!("{:.3}", e.max_um));
        out += &format!(
            "{:<28} {:<10} {:>10.3} {:>10.3} {:>11} {:>9.2}\n",
            r.path, r.case, r.feed.rms_um, r.feed.max_um, rapid, r.duration_s
        );
    }
    out
}
