//! `pantograph circle`: command a circle, and with `--wait` follow it to its end and score it.

use std::io::IsTerminal;

use anyhow::{anyhow, bail, Result};
use panto_controller::Circle;
use panto_model::units::{parse_length_m, parse_point_m, parse_time_s};
use panto_protocol::{keys, TrajectoryCommand, Truth};
use panto_sim::report;
use panto_supervisor::distributed::follow_circle;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// Diameter, e.g. 100um (or give --radius).
    #[arg(long, value_parser = parse_length_m, conflicts_with = "radius")]
    diameter: Option<f64>,
    /// Radius, e.g. 50um.
    #[arg(long, value_parser = parse_length_m)]
    radius: Option<f64>,
    /// Centre x,y, e.g. 15mm,65mm.
    #[arg(long, value_parser = parse_point_m, default_value = "15mm,65mm")]
    center: [f64; 2],
    /// Time of one turn.
    #[arg(long, value_parser = parse_time_s, default_value = "2s")]
    period: f64,
    #[arg(long, default_value_t = 3.0)]
    turns: f64,
    /// Smooth speed ramp at start and end.
    #[arg(long, value_parser = parse_time_s, default_value = "0.5s")]
    ramp: f64,
    /// Follow the circle to its end and print the error table.
    #[arg(long)]
    wait: bool,
    /// With --wait: print the result as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let radius_m = match (args.diameter, args.radius) {
        (Some(d), None) => d / 2.0,
        (None, Some(r)) => r,
        _ => bail!("--diameter or --radius: give one"),
    };
    let circle = Circle {
        center_m: args.center,
        radius_m,
        period_s: args.period,
        turns: args.turns,
        ramp_s: args.ramp,
    };
    let client = args.bus.client()?;
    // Subscribed before the circle is commanded: its first step is not missed.
    let mut truth = match args.wait {
        true => Some(
            client
                .bus
                .subscriber::<Truth>(&keys::truth(&client.robot), 1 << 16)?,
        ),
        false => None,
    };
    let ack = client.trajectory(TrajectoryCommand::Circle(circle.into()))?;
    if !ack.accepted {
        bail!("circle refused: {}", ack.reason);
    }
    let Some(truth) = truth.as_mut() else {
        println!(
            "circle accepted: {:.1} µm radius, {} turns of {} s ({:.2} s)",
            radius_m * 1e6,
            args.turns,
            args.period,
            circle.duration_s()
        );
        return Ok(());
    };
    // Progress on a terminal only: piped, it would be one long line of percentages.
    let show = !args.json && std::io::stderr().is_terminal();
    let mut progress = |done: u64, total: u64| {
        if show {
            eprint!("\r  {:>3}%", 100 * done / total.max(1));
        }
    };
    let followed = follow_circle(&client, truth, circle, &mut progress).map_err(|e| anyhow!(e))?;
    if show {
        eprintln!();
    }
    if followed.missing > 0 {
        eprintln!(
            "warning: {} of {} truth samples were lost on the way here; scored the rest",
            followed.missing, followed.result.steps
        );
    }
    if args.json {
        println!("{}", serde_json::json!({ "cases": [followed.result] }));
    } else {
        print!("{}", report::experiment_table(&[followed.result]));
    }
    Ok(())
}
