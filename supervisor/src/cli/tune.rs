//! `pantograph tune`: control gains for the configured robot, rate and estimate delay, searched
//! over a Monte Carlo of robots with a stability margin and a robustness check (see
//! [`panto_sim::tune`]); or, with `--delays`, what each estimate delay costs (see
//! [`panto_sim::delay_study`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use panto_model::units::{parse_frequency_hz, parse_length_m};
use panto_model::Config;
use panto_recording::{delay_figure, output};
use panto_sim::delay_study::{self, DelayOptions, DelayStudy};
use panto_sim::experiment::CircleSpec;
use panto_sim::tune::{self, Gains, TuneOptions, TuneReport};
use panto_sim::validation;

use super::{parse_circle, toml_of, Common};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Random robots of the Monte Carlo (drawn from the configured uncertainty).
    #[arg(long, default_value_t = 8)]
    robots: usize,
    /// Circles scored, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_circle, default_values = ["d100um", "d10mm"])]
    circles: Vec<CircleSpec>,
    /// Turns per run (overrides trajectory.turns; scored after the first period).
    #[arg(long, default_value_t = 1.5)]
    turns: f64,
    /// Candidates to try (each passes the stability check before it runs).
    #[arg(long, default_value_t = 40)]
    budget: usize,
    /// Stability margin: stable over the configured Mn/M range widened by this factor.
    #[arg(long, default_value_t = 1.2)]
    margin: f64,
    /// Each Δl of a random robot is uniform in ±this.
    #[arg(long, default_value = "0.2mm", value_parser = parse_length_m)]
    tolerance: f64,
    /// Worker threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// After tuning: the chosen gains on this many robots the tuner did not see (another
    /// seed), their p95 error against the tuning robots'.
    #[arg(long, default_value_t = 0, value_name = "ROBOTS")]
    validate: usize,
    /// Write the configuration with the chosen gains here (TOML).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Instead of tuning: the delay study over these estimate delays, e.g. 0..20.
    #[arg(long, value_parser = parse_delays, value_name = "FROM..TO")]
    delays: Option<Delays>,
    /// Rates of the delay study, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_frequency_hz, default_values = ["10kHz", "1kHz"])]
    rates: Vec<f64>,
    /// With --delays: the figure (.png or .svg).
    #[arg(long, value_name = "FIG")]
    figure: Option<PathBuf>,
}

/// The estimate delays of the study, in steps.
#[derive(Debug, Clone)]
pub struct Delays(Vec<u32>);

/// `A..B` (inclusive) or one number.
fn parse_delays(s: &str) -> Result<Delays, String> {
    let bad = || format!("{s:?}: expected FROM..TO (steps, inclusive), e.g. 0..20");
    let (from, to) = match s.split_once("..") {
        Some((a, b)) => (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?),
        None => {
            let d = s.parse().map_err(|_| bad())?;
            (d, d)
        }
    };
    if from > to || to > 200 {
        return Err(format!(
            "{s:?}: FROM must not exceed TO, and TO at most 200 steps"
        ));
    }
    Ok(Delays((from..=to).collect()))
}

pub fn run(args: Args) -> Result<()> {
    let configured = args.common.config()?;
    let mut config = configured;
    if !(args.turns.is_finite() && args.turns > 1.0) {
        bail!(
            "--turns: must be > 1 (the first period is not scored), got {}",
            args.turns
        );
    }
    config.trajectory.turns = args.turns;
    config.validate().context("--turns")?;
    if !(args.margin.is_finite() && args.margin >= 1.0) {
        bail!("--margin: must be >= 1, got {}", args.margin);
    }
    if args.robots == 0 || args.budget == 0 {
        bail!("--robots and --budget: must be at least 1");
    }
    if let Some(Delays(delays)) = &args.delays {
        return study(&args, &config, delays);
    }
    let options = TuneOptions {
        robots: args.robots,
        circles: args.circles.clone(),
        budget: args.budget,
        seed: args.common.seed,
        min_margin: args.margin,
        tolerance_m: args.tolerance,
        threads: args.threads,
    };
    let bar = output::progress_bar(args.budget as u64, "candidates");
    let report = tune::tune(&config, &options, &|done, _| bar.set_position(done as u64))
        .map_err(|e| anyhow!(e))?;
    bar.finish_and_clear();
    let validation = match args.validate {
        0 => None,
        n => Some(
            validation::validate(
                &config,
                &report.chosen.gains,
                &options,
                n,
                args.common.seed.wrapping_add(0x5eed),
            )
            .map_err(|e| anyhow!(e))?,
        ),
    };
    if let Some(path) = &args.out {
        // The configuration as given (its own turns), with the chosen gains.
        let tuned =
            validation::tuned_config(&configured, &report.chosen.gains).map_err(|e| anyhow!(e))?;
        std::fs::write(path, toml_of(&tuned)?).with_context(|| path.display().to_string())?;
    }
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({ "tune": report, "validation": validation })
        );
    } else {
        print!("{}", table(&report, &config));
        if let Some(v) = &validation {
            println!(
                "\non {} robots the tuner did not see (seed {}): p95 of (RMS + max)/2 {:.3} µm, \
                 against {:.3} µm on the tuning robots: ×{:.2}",
                v.robots, v.seed, v.unseen_p95_um, v.tuned_p95_um, v.ratio
            );
        }
        if let Some(path) = &args.out {
            println!(
                "\nWritten to {}: the configuration with the chosen gains.",
                path.display()
            );
        }
    }
    Ok(())
}

fn gains_row(out: &mut String, label: &str, g: &Gains, margin: f64, score: Option<f64>) {
    let _ = writeln!(
        out,
        "{label:<10} {:>9.0} {:>12.0} {:>9.1} {:>8.3} {:>8.2} {:>7}",
        g.dob_gain_rad_s,
        g.velocity_filter_rad_s,
        g.wn_rad_s,
        g.ik_gain_per_step,
        margin,
        score.map_or("-".to_string(), |s| format!("{s:.3}"))
    );
}

/// The report for people.
pub fn table(r: &TuneReport, config: &Config) -> String {
    let mut out = String::new();
    let refused = r.tried.iter().filter(|t| t.refused.is_some()).count();
    let _ = writeln!(
        out,
        "Tuned at {:.0} Hz, estimate delay {} step(s), on {} random robots: {} candidates, {} refused \
         (stability margin below the required, or fragile).",
        r.rate_hz,
        r.estimate_delay_steps,
        r.robots,
        r.tried.len(),
        refused
    );
    let _ = writeln!(
        out,
        "Score: mean over robots and circles of (RMS + max)/2 relative to the configured gains.\n"
    );
    let _ = writeln!(
        out,
        "{:<10} {:>9} {:>12} {:>9} {:>8} {:>8} {:>7}",
        "gains", "g rad/s", "filter rad/s", "ωn rad/s", "IK k·Ts", "margin", "score"
    );
    gains_row(
        &mut out,
        "configured",
        &r.base.gains,
        r.base.margin,
        r.base.score,
    );
    if r.paper.gains != r.base.gains {
        let p = &r.paper;
        gains_row(&mut out, "paper", &p.gains, p.margin, p.score);
    }
    gains_row(
        &mut out,
        "chosen",
        &r.chosen.gains,
        r.chosen.margin,
        r.chosen.score,
    );
    let mut best: Vec<_> = r.tried.iter().filter(|t| t.score.is_some()).collect();
    best.sort_by(|a, b| {
        a.score
            .unwrap_or(f64::INFINITY)
            .total_cmp(&b.score.unwrap_or(f64::INFINITY))
    });
    for t in best.iter().take(5) {
        let label = if t.refused.is_some() {
            "fragile"
        } else {
            "tried"
        };
        gains_row(&mut out, label, &t.gains, t.margin, t.score);
    }
    circle_and_robustness_rows(&mut out, r);
    let k = r.chosen.gains;
    let _ = writeln!(
        out,
        "\n[control] kp_per_s2 = {:.1}, kv_per_s = {:.1}, dob_gain_rad_s = {:.1}, velocity_filter_rad_s = {:.1}, ik_gain_per_step = {:.3} (rate {} Hz)",
        k.wn_rad_s * k.wn_rad_s,
        2.0 * k.wn_rad_s,
        k.dob_gain_rad_s,
        k.velocity_filter_rad_s,
        k.ik_gain_per_step,
        config.control.rate_hz
    );
    out
}

/// Each circle's errors with the configured, the paper's and the chosen gains, then how the
/// gains hold up under each robustness condition.
fn circle_and_robustness_rows(out: &mut String, r: &TuneReport) {
    let _ = writeln!(
        out,
        "\n{:<8} {:<10} {:>12} {:>12} {:>13}",
        "circle", "gains", "mean rms µm", "mean max µm", "worst max µm"
    );
    let paper = r.paper.gains != r.base.gains;
    for (i, (c, b)) in r.chosen_errors.iter().zip(&r.base_errors).enumerate() {
        let mut rows = vec![("configured", b)];
        if let Some(p) = r.paper_errors.get(i).filter(|_| paper) {
            rows.push(("paper", p));
        }
        rows.push(("chosen", c));
        for (label, e) in rows {
            let _ = writeln!(
                out,
                "{:<8} {label:<10} {:>12.3} {:>12.3} {:>13.3}",
                e.circle, e.mean_rms_um, e.mean_max_um, e.worst_max_um
            );
        }
    }
    let _ = writeln!(
        out,
        "\nrobustness, mean (RMS + max)/2 µm on {} robots:",
        r.robots.min(4)
    );
    let um = |v: Option<f64>| v.map_or("refused".to_string(), |v| format!("{v:.3}"));
    for s in &r.robustness {
        let _ = writeln!(
            out,
            "  {:<28} chosen {:>9}  configured {:>9}  paper {:>9}",
            s.condition,
            um(s.chosen_um),
            um(s.base_um),
            um(s.paper_um)
        );
    }
}

fn study(args: &Args, config: &Config, delays: &[u32]) -> Result<()> {
    let circle = args
        .circles
        .first()
        .cloned()
        .ok_or_else(|| anyhow!("--circles: give one"))?;
    let options = DelayOptions {
        rates_hz: args.rates.clone(),
        delays: delays.to_vec(),
        budget: args.budget,
        robots: args.robots,
        circle,
        seed: args.common.seed,
        min_margin: args.margin,
        tolerance_m: args.tolerance,
        threads: args.threads,
    };
    let total = (options.rates_hz.len() * delays.len()) as u64;
    let bar = output::progress_bar(total, "delays");
    let study = delay_study::study(config, &options, &|done, _| bar.set_position(done as u64))
        .map_err(|e| anyhow!(e))?;
    bar.finish_and_clear();
    if let Some(path) = &args.figure {
        delay_figure::draw(&study, path, (900, 600))?;
    }
    if args.common.json {
        println!("{}", serde_json::to_string(&study)?);
    } else {
        print!("{}", study_table(&study));
    }
    Ok(())
}

/// The delay study for people.
pub fn study_table(s: &DelayStudy) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Task-dob error for each estimate delay, gains retuned per delay ({}, {} robots):\n",
        s.circle, s.robots
    );
    let _ = writeln!(
        out,
        "{:>8} {:>5} {:>9} {:>11} {:>11} {:>8} {:>9} {:>7} {:>7}",
        "rate Hz",
        "d",
        "delay ms",
        "mean rms µm",
        "mean max µm",
        "g rad/s",
        "filter",
        "ωn",
        "margin"
    );
    for p in &s.points {
        match p.gains {
            Some(g) => {
                let _ = writeln!(
                    out,
                    "{:>8.0} {:>5} {:>9.2} {:>11.3} {:>11.3} {:>8.0} {:>9.0} {:>7.1} {:>7.2}",
                    p.rate_hz,
                    p.delay_steps,
                    p.delay_ms,
                    p.mean_rms_um,
                    p.mean_max_um,
                    g.dob_gain_rad_s,
                    g.velocity_filter_rad_s,
                    g.wn_rad_s,
                    p.margin
                );
            }
            None => {
                let _ = writeln!(
                    out,
                    "{:>8.0} {:>5} {:>9.2}   no candidate passed the stability check",
                    p.rate_hz, p.delay_steps, p.delay_ms
                );
            }
        }
    }
    for j in &s.joint_space {
        let _ = writeln!(
            out,
            "\nat {:.0} Hz joint-space measurement gives {:.1} µm RMS ({:.1} max); task-dob beats it 100× up to {}",
            j.rate_hz,
            j.mean_rms_um,
            j.mean_max_um,
            match s.longest_delay_beating(j.rate_hz, 100.0) {
                Some(d) => format!("d = {d} ({:.2} ms)", f64::from(d) * 1e3 / j.rate_hz),
                None => "no delay tried".to_string(),
            }
        );
    }
    out
}
