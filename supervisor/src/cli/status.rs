//! `pantograph status`: which nodes are alive, their step rate, latency, overruns and decode
//! errors, and why the robot is degraded when it is.

use anyhow::Result;
use panto_protocol::{Node, NodeStats};
use panto_supervisor::client::Snapshot;
use panto_supervisor::health::degraded_reasons;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let client = args.bus.client()?;
    let Snapshot {
        alive,
        stats,
        silent,
        controller,
        config,
    } = client.snapshot()?;
    let silent_nodes: Vec<Node> = silent.iter().map(|(n, _)| *n).collect();
    let degraded = degraded_reasons(&alive, &silent_nodes, &stats, controller.as_ref());
    if args.json {
        let silent: Vec<_> = silent
            .iter()
            .map(|(node, error)| serde_json::json!({ "node": node, "error": error }))
            .collect();
        println!(
            "{}",
            serde_json::json!({ "robot": client.robot, "alive": alive, "stats": stats, "silent": silent, "controller": controller, "config": config, "degraded": degraded })
        );
        return Ok(());
    }
    println!(
        "robot {}: alive: {}",
        client.robot,
        if alive.is_empty() {
            "none".to_string()
        } else {
            let names: Vec<&str> = alive.iter().map(|n| n.name()).collect();
            names.join(", ")
        }
    );
    print_node_table(&alive, &stats, &silent);
    if let Some(c) = stats.iter().find_map(|s| s.controller()) {
        println!(
            "controller: estimate age p50 {} µs, p99 {} µs, max {} µs; estimates fresh {}, stale {}, missing {}",
            c.estimate_age_p50_us,
            c.estimate_age_p99_us,
            c.estimate_age_max_us,
            c.estimates_fresh,
            c.estimates_stale,
            c.estimates_missing
        );
    }
    for s in stats.iter().filter(|s| s.realtime != Default::default()) {
        println!("{}: realtime: {}", s.node.name(), s.realtime.describe());
    }
    for reason in &degraded {
        println!("DEGRADED: {reason}");
    }
    if let Some(c) = controller {
        let at = c.position_m.map_or(String::new(), |p| {
            format!(", at {:.4},{:.4} mm", p[0] * 1e3, p[1] * 1e3)
        });
        let line = match c.line {
            0 => String::new(),
            n => format!(", line {n}"),
        };
        println!(
            "controller: {:?} measurement, DOB {} (weight {:.2}), {:?}, t = {:.2} / {:.2} s{at}{line}",
            c.measurement,
            if c.dob { "on" } else { "off" },
            c.dob_weight,
            c.motion,
            c.trajectory_time_s,
            c.trajectory_duration_s
        );
    }
    if let Some(c) = config {
        println!(
            "gains: Kp {} 1/s², Kv {} 1/s at {} Hz, estimate delay {} step(s)",
            c.kp_per_s2, c.kv_per_s, c.rate_hz, c.estimate_delay_steps
        );
    }
    Ok(())
}

/// One line per node: its stepping, steps, rate and latencies, or why it is missing.
fn print_node_table(alive: &[Node], stats: &[NodeStats], silent: &[(Node, String)]) {
    println!(
        "{:<11} {:<9} {:>10} {:>11} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}",
        "node",
        "stepping",
        "steps",
        "rate Hz",
        "p50 µs",
        "p99 µs",
        "max µs",
        "overrun",
        "decode",
        "stale"
    );
    for s in stats {
        println!(
            "{:<11} {:<9} {:>10} {:>11.0} {:>9.1} {:>9.1} {:>9.1} {:>8} {:>8} {:>8}",
            s.node.name(),
            s.stepping.name(),
            s.steps,
            s.step_rate_hz,
            s.latency_p50_us,
            s.latency_p99_us,
            s.latency_max_us,
            s.overruns,
            s.decode_errors,
            s.stale_samples
        );
    }
    for node in Node::ALL.iter().filter(|n| !alive.contains(n)) {
        println!("{:<11} NOT ALIVE", node.name());
    }
    for (node, error) in silent {
        println!("{:<11} NOT ANSWERING: {error}", node.name());
    }
}
