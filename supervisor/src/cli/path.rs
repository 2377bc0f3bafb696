//! `pantograph path FILE`: read a G-code program or a CSV of waypoints and time it within the
//! configured limits from where the robot is, send it to the running controller in parts,
//! which checks every sample before it starts it (with `--wait`: follow it to its end and
//! score it). With `--check`: validate and time it and print the timing and the peaks; nothing
//! moves and no stack is needed. `move` and `line` are the same for one motion.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{anyhow, bail, Result};
use nalgebra::Vector2;
use panto_model::units::{parse_length_m, parse_point_m};
use panto_model::Config;
use panto_path::{Program, ReadOptions, TimedPath};
use panto_protocol::{keys, MotionState, Truth};
use panto_supervisor::distributed::{follow_path, start_path};

use super::{BusArgs, Common};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    #[command(flatten)]
    motion: MotionArgs,
    /// A G-code program (.ngc, .nc, .gcode, ...) or waypoints (.csv with a header such as
    /// x_mm,y_mm or t_s,x_mm,y_mm).
    file: PathBuf,
    /// Corner blending tolerance, e.g. 0.2mm (default limits.blend_tolerance_m; G64 P
    /// overrides it in a program).
    #[arg(long, value_parser = parse_length_m)]
    tolerance: Option<f64>,
    /// Accept the tool words of a G-code program (M3/M4/M5, S, T, M6, coolant) and ignore them.
    #[arg(long)]
    ignore_tool_words: bool,
}

/// What `path`, `move` and `line` share: the stack, the speed, and `--check`.
#[derive(clap::Args)]
pub struct MotionArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Validate and time the path and print what it asks; move nothing (no stack needed).
    #[arg(long)]
    check: bool,
    /// Ceiling on the end-effector speed, e.g. 10mm/s (at most limits.speed_m_s).
    #[arg(long, value_parser = parse_speed_m_s)]
    speed: Option<f64>,
    /// With --check: where the robot starts, e.g. 15mm,65mm (default: the work point
    /// trajectory.center_m). On a stack the path starts where the robot is.
    #[arg(long, value_parser = parse_point_m)]
    from: Option<[f64; 2]>,
    /// Follow the path to its end and print the error along it (feed moves; rapids beside).
    #[arg(long, conflicts_with = "check")]
    wait: bool,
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
    let config = args.motion.config(&args.common)?;
    let options = ReadOptions {
        tolerance_m: args.tolerance.unwrap_or(config.limits.blend_tolerance_m),
        ignore_tool_words: args.ignore_tool_words,
    };
    let file = &args.file;
    let name = file.display().to_string();
    args.motion.run(&args.common, &config, &name, |from| {
        panto_sim::paths::read(file, &options, from).map_err(anyhow::Error::msg)
    })
}

impl MotionArgs {
    /// The configuration with `--speed` applied.
    pub fn config(&self, common: &Common) -> Result<Config> {
        let mut config = common.config()?;
        if let Some(speed) = self.speed {
            if speed > config.limits.speed_m_s {
                bail!(
                    "--speed {} mm/s is over limits.speed_m_s = {} mm/s",
                    speed * 1e3,
                    config.limits.speed_m_s * 1e3
                );
            }
            config.limits.speed_m_s = speed;
        }
        Ok(config)
    }

    /// `program(from)` timed from where the robot starts, checked (`--check`) or sent to the
    /// running controller and started there.
    pub fn run(
        &self,
        common: &Common,
        config: &Config,
        name: &str,
        program: impl FnOnce(Vector2<f64>) -> Result<Program>,
    ) -> Result<()> {
        if self.check {
            let from = Vector2::from(self.from.unwrap_or(config.trajectory.center_m));
            let timed = time(config, name, program(from)?, from)?;
            return print_check(config, name, &timed, common.json);
        }
        if self.from.is_some() {
            bail!("--from: only with --check; on a stack the path starts where the robot is");
        }
        let client = self.bus.client()?;
        let status = client.controller_status()?;
        if status.motion == MotionState::Moving {
            bail!("the robot is moving: wait for the end of its motion (`pantograph status`), or `pantograph stop` it");
        }
        let Some(at) = status.position_m else {
            bail!("the controller has received no sample yet: where the robot is is not known (is the plant running?)");
        };
        let from = Vector2::from(at);
        let timed = Arc::new(time(config, name, program(from)?, from)?);
        let show = !common.json && std::io::stderr().is_terminal();
        let upload = client.upload_path(&timed, &mut |sent, all| {
            if show {
                eprint!("\r  sending {sent} of {all} samples");
            }
        })?;
        if show {
            eprintln!();
        }
        // Subscribed before the path starts: its first step is not missed.
        let mut truth = match self.wait {
            true => Some(
                client
                    .bus
                    .subscriber::<Truth>(&keys::truth(&client.robot), 1 << 16)?,
            ),
            false => None,
        };
        start_path(&client, upload).map_err(|e| anyhow!(e))?;
        let Some(truth) = truth.as_mut() else {
            if common.json {
                println!(
                    "{}",
                    serde_json::json!({ "path": name, "upload": upload, "samples": timed.points.len(), "duration_s": timed.duration_s() })
                );
            } else {
                println!(
                    "{name}: started, {} samples, {:.3} s (`pantograph status` shows its progress)",
                    timed.points.len(),
                    timed.duration_s()
                );
            }
            return Ok(());
        };
        let mut progress = |done: u64, total: u64| {
            if show {
                eprint!("\r  {:>3}%", 100 * done / total.max(1));
            }
        };
        let followed = follow_path(&client, truth, config, name, &timed, &mut progress)
            .map_err(|e| anyhow!(e))?;
        if show {
            eprintln!();
        }
        if followed.missing > 0 {
            eprintln!(
                "warning: {} of {} truth samples were lost on the way here; scored the rest",
                followed.missing, followed.result.steps
            );
        }
        match common.json {
            true => println!("{}", serde_json::json!({ "paths": [followed.result] })),
            false => print!("{}", super::experiment::paths_table(&[followed.result])),
        }
        Ok(())
    }
}

/// `program` timed from `from`; a refusal names the path.
fn time(config: &Config, name: &str, program: Program, from: Vector2<f64>) -> Result<TimedPath> {
    let robot = panto_path::Robot::from_config(config);
    panto_path::time(&robot, &program, from).map_err(|e| anyhow!("{name}: {e}"))
}

/// What `--check` prints of a timed path.
fn print_check(config: &Config, name: &str, timed: &TimedPath, json: bool) -> Result<()> {
    let r = &timed.report;
    let l = &config.limits;
    let allowed_a = l.feedforward_current_share * config.robot.current_limit_a;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "file": name,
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
    println!("{name}: accepted, nothing moved");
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
