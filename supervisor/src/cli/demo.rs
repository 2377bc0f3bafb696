//! `pantograph demo`: the nodes on loopback, the paper's four cases across processes, the
//! table, shut down.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use panto_controller::Case;
use panto_model::Config;
use panto_protocol::Stepping;
use panto_recording::output;
use panto_sim::experiment::{CaseResult, CircleSpec};
use panto_sim::report;
use panto_supervisor::distributed::run_case;
use panto_supervisor::launcher::free_endpoint;
use panto_supervisor::recorder::Recorder;

use super::{
    load_config_file, parse_case, parse_circle, start_local_nodes, toml_of, CaseArg, LaunchArgs,
    LOOPBACK_LOWLATENCY,
};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    launch: LaunchArgs,
    /// Cases, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_case, default_values_t = Case::ALL.map(CaseArg))]
    cases: Vec<CaseArg>,
    /// Circle.
    #[arg(long, default_value = "d100um", value_parser = parse_circle)]
    circle: CircleSpec,
    /// Turns per case (overrides trajectory.turns; scored after the first period).
    #[arg(long, default_value_t = 1.25)]
    turns: f64,
    /// Seed of the PSD noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print one JSON object, as `experiment --json`.
    #[arg(long)]
    json: bool,
    /// Folder for one recording and one figure per case, and the joint-vs-task figure.
    #[arg(long, default_value = "out", value_name = "DIR")]
    out: PathBuf,
    /// Only the table: no recordings or figures.
    #[arg(long)]
    no_out: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut config = load_config_file(args.launch.config.as_deref())?;
    config.trajectory.turns = args.turns;
    config.validate().context("--turns")?;
    let dir = std::env::temp_dir().join(format!("pantograph-demo-{}", std::process::id()));
    let launch_args = files_for_the_nodes(&args.launch, &config, &dir)?;
    let hub = free_endpoint()?;
    if !args.json {
        println!("pantograph demo: starting plant-sim, observer and controller on loopback ({hub}), lockstep");
    }
    if !args.no_out {
        output::create_dir(&args.out)?;
    }
    let (client, mut nodes) =
        start_local_nodes(&launch_args, &hub, Stepping::Lockstep, vec![], vec![])?;
    let mut results: Vec<CaseResult> = Vec::new();
    let mut traces = Vec::new();
    let mut written = Vec::new();
    let started = std::time::Instant::now();
    for CaseArg(case) in &args.cases {
        let bar = output::progress_bar(0, case.name());
        let mut progress = |done: u64, total: u64| {
            bar.set_length(total);
            bar.set_position(done);
        };
        let recording = args
            .out
            .join(format!("{}.mcap", output::stem(&args.circle, *case)));
        let recorder = match args.no_out {
            true => None,
            false => Some(Recorder::start(&client.bus, &client.robot, &recording)?),
        };
        let result = run_case(
            &client,
            &config,
            *case,
            &args.circle,
            args.seed,
            None,
            &mut progress,
        );
        bar.finish_and_clear();
        results.push(result.map_err(|e| anyhow!("{}: {e}", case.name()))?);
        if let Some(recorder) = recorder {
            let summary = recorder.stop()?;
            if summary.gaps() > 0 || summary.dropped > 0 {
                tracing::warn!(
                    gaps = summary.gaps(),
                    dropped = summary.dropped,
                    "{}: the recording missed samples",
                    recording.display()
                );
            }
            traces.push((*case, output::trace_of_recording(&recording, None)?));
            written.push(recording);
        }
    }
    if !args.no_out {
        written.extend(output::write_figures(
            &args.out,
            &args.circle.name,
            &traces,
        )?);
    }
    let elapsed = started.elapsed();
    let killed = nodes.shutdown(Duration::from_secs(3));
    let _ = std::fs::remove_dir_all(&dir);
    print_results(&args, &config, &results, elapsed, &written);
    if !killed.is_empty() {
        bail!("had to kill {} at shutdown", killed.join(", "));
    }
    Ok(())
}

/// The files the nodes read: the effective configuration, and zenoh's low-latency transport
/// for this closed set of processes unless the user gave a Zenoh file.
fn files_for_the_nodes(launch: &LaunchArgs, config: &Config, dir: &Path) -> Result<LaunchArgs> {
    std::fs::create_dir_all(dir)?;
    let config_path = dir.join("robot.toml");
    std::fs::write(&config_path, toml_of(config)?)?;
    let mut launch_args = launch.clone();
    launch_args.config = Some(config_path);
    if launch_args.zenoh.is_none() {
        let zenoh_path = dir.join("zenoh.json5");
        std::fs::write(&zenoh_path, LOOPBACK_LOWLATENCY)?;
        launch_args.zenoh = Some(zenoh_path);
    }
    Ok(launch_args)
}

/// The table (or, with --json, the results) and the files written.
fn print_results(
    args: &Args,
    config: &Config,
    results: &[CaseResult],
    elapsed: Duration,
    written: &[PathBuf],
) {
    if args.json {
        println!("{}", serde_json::json!({ "cases": results }));
        return;
    }
    let steps: u64 = results.iter().map(|r| r.steps).sum();
    println!(
        "\nAcross processes: {}\n{} steps in {:.1} s ({:.0} lockstep steps/s over zenoh).\n",
        report::describe_conditions(config, args.seed),
        steps,
        elapsed.as_secs_f64(),
        steps as f64 / elapsed.as_secs_f64()
    );
    print!("{}", report::experiment_table(results));
    let cases: Vec<Case> = args.cases.iter().map(|c| c.0).collect();
    print!("\n{}", report::case_legend(&cases));
    println!(
        "\nThe same run in one process gives the same numbers: `pantograph experiment --circles {} --turns {} --seed {}`",
        args.circle.name, args.turns, args.seed
    );
    if !written.is_empty() {
        println!("\nWritten to {}:", args.out.display());
        for path in written {
            println!("  {}", path.display());
        }
    }
}
