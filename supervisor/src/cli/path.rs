//! `pantograph path FILE --check`: read a G-code program or a CSV of waypoints, time it within
//! the configured limits, check every sample, and print the timing and the peaks; nothing moves
//! and no stack is needed.

use std::path::PathBuf;

use anyhow::{bail, Result};
use nalgebra::Vector2;
use panto_model::units::{parse_length_m, parse_point_m};
use panto_path::ReadOptions;

use super::Common;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// A G-code program (.ngc, .nc, .gcode, ...) or waypoints (.csv with a header such as
    /// x_mm,y_mm or t_s,x_mm,y_mm).
    file: PathBuf,
    /// Validate and time the path and print what it asks; move nothing.
    #[arg(long)]
    check: bool,
    /// Ceiling on the end-effector speed, e.g. 10mm/s (at most limits.speed_m_s).
    #[arg(long, value_parser = parse_speed_m_s)]
    speed: Option<f64>,
    /// Where the robot starts, e.g. 15mm,65mm (default: the work point trajectory.center_m).
    #[arg(long, value_parser = parse_point_m)]
    from: Option<[f64; 2]>,
    /// Corner blending tolerance, e.g. 0.2mm (default limits.blend_tolerance_m; G64 P
    /// overrides it in a program).
    #[arg(long, value_parser = parse_length_m)]
    tolerance: Option<f64>,
    /// Accept the tool words of a G-code program (M3/M4/M5, S, T, M6, coolant) and ignore them.
    #[arg(long)]
    ignore_tool_words: bool,
}

/// A speed such as `10mm/s` or `0.01m/s`.
pub fn parse_speed_m_s(text: &str) -> Result<f64, String> {
    let length = text
        .strip_suffix("/s")
        .ok_or_else(|| format!("{text:?}: a speed with its unit, e.g. 10mm/s"))?;
    let v = parse_length_m(length).map_err(|e| e.to_string())?;
    if v.is_nan() || v <= 0.0 {
        return Err(format!("{text:?}: a speed is > 0"));
    }
    Ok(v)
}

pub fn run(args: Args) -> Result<()> {
    let mut config = args.common.config()?;
    if let Some(speed) = args.speed {
        if speed > config.limits.speed_m_s {
            bail!(
                "--speed {} mm/s is over limits.speed_m_s = {} mm/s",
                speed * 1e3,
                config.limits.speed_m_s * 1e3
            );
        }
        config.limits.speed_m_s = speed;
    }
    if !args.check {
        bail!(
            "sending a path to a running controller is not available yet: use --check to \
             validate and time it, or `pantograph experiment --paths FILE` to run it in-process"
        );
    }
    let from = Vector2::from(args.from.unwrap_or(config.trajectory.center_m));
    let options = ReadOptions {
        tolerance_m: args.tolerance.unwrap_or(config.limits.blend_tolerance_m),
        ignore_tool_words: args.ignore_tool_words,
    };
    let timed =
        panto_sim::paths::load(&config, &args.file, &options, from).map_err(anyhow::Error::msg)?;
    let r = &timed.report;
    let l = &config.limits;
    let allowed_a = l.feedforward_current_share * config.robot.current_limit_a;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({
                "file": args.file.display().to_string(),
                "samples": timed.points.len(),
                "period_s": timed.period_s,
                "duration_s": timed.duration_s(),
                "optimal_s": r.optimal_s,
                "smoothing_s": r.smoothing_s,
                "rapid_s": r.rapid_s,
                "dwell_s": r.dwell_s,
                "contours": r.contours,
                "feed_length_m": r.feed_length_m,
                "peak_speed_m_s": r.peaks.speed_m_s,
                "peak_acceleration_m_s2": r.peaks.acceleration_m_s2,
                "peak_joint_speed_rad_s": r.peaks.joint_speed_rad_s,
                "peak_current_a": r.peaks.current_a,
                "notes": r.notes,
            })
        );
        return Ok(());
    }
    println!("{}: accepted, nothing moved", args.file.display());
    for note in &r.notes {
        println!("  note: {note}");
    }
    println!(
        "  {} samples of {} ms: {:.3} s in all ({} contours, {:.3} mm of feed: {:.3} s time-optimal, \
         +{:.3} s of jerk smoothing; {:.3} s of rapids, {:.3} s of dwells)",
        timed.points.len(),
        timed.period_s * 1e3,
        timed.duration_s(),
        r.contours,
        r.feed_length_m * 1e3,
        r.optimal_s,
        r.smoothing_s,
        r.rapid_s,
        r.dwell_s,
    );
    let p = &r.peaks;
    println!(
        "  peaks: speed {:.2} of {:.2} mm/s, acceleration {:.3} of {:.3} m/s², joint speed {:.3}/{:.3} of {:.3} rad/s, current {:.3}/{:.3} of {:.3} A",
        p.speed_m_s * 1e3,
        l.speed_m_s * 1e3,
        p.acceleration_m_s2,
        l.acceleration_m_s2,
        p.joint_speed_rad_s[0],
        p.joint_speed_rad_s[1],
        l.joint_speed_rad_s,
        p.current_a[0],
        p.current_a[1],
        allowed_a,
    );
    println!(
        "  every sample is in the workspace, {} or more from a singularity (control.singularity_min_sin), within every limit",
        config.control.singularity_min_sin
    );
    Ok(())
}
