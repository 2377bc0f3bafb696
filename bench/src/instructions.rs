//! Instructions per closed-loop step, counted by callgrind: a figure that does not move with
//! the host's clock or its neighbours, unlike steps per second.
//!
//! The command is `pantograph experiment --cases task-dob --circles d100um --turns 1 --no-out`
//! (start-up and scoring included), run three times: as shipped, with the step code compiled
//! for the instruction set this CPU has ([`panto_model::isa`]); the same on the x86-64
//! baseline (`PANTO_ISA=baseline`); and the textbook form on the baseline (`--textbook-truth`:
//! `sin_cos` and a matrix inverse at every RK4 stage). All three must print the same table.

use std::path::Path;
use std::process::{Command, Stdio};

use panto_model::isa::{Isa, BASELINE};
use panto_model::Config;
use panto_sim::experiment::{circle, Scorer};
use serde::{Deserialize, Serialize};

/// The experiment callgrind runs (after the program).
pub const COMMAND: [&str; 8] = [
    "experiment",
    "--cases",
    "task-dob",
    "--circles",
    "d100um",
    "--turns",
    "1",
    "--no-out",
];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instructions {
    /// Closed-loop steps the command takes.
    pub steps: u64,
    /// The instruction set the shipped count ran on (`x86-64-v3`, or `baseline`).
    pub isa: String,
    /// Instructions of the whole command, over `steps`.
    pub per_step: f64,
    /// The same on the baseline instruction set.
    pub baseline_per_step: f64,
    /// The textbook truth integration on the baseline.
    pub textbook_per_step: f64,
    /// `per_step / textbook_per_step`.
    pub ratio_to_textbook: f64,
    /// All three printed the same table.
    pub same_table: bool,
}

/// Both counts, or None when valgrind is not installed.
pub fn instructions(program: &Path) -> anyhow::Result<Option<Instructions>> {
    let Some(fast) = count(program, false, false)? else {
        return Ok(None);
    };
    let Some(baseline) = count(program, false, true)? else {
        return Ok(None);
    };
    let Some(textbook) = count(program, true, true)? else {
        return Ok(None);
    };
    let steps = steps()?;
    let per_step = fast.0 as f64 / steps as f64;
    let textbook_per_step = textbook.0 as f64 / steps as f64;
    Ok(Some(Instructions {
        steps,
        isa: Isa::detect().name().to_string(),
        per_step,
        baseline_per_step: baseline.0 as f64 / steps as f64,
        textbook_per_step,
        ratio_to_textbook: per_step / textbook_per_step,
        same_table: fast.1 == baseline.1 && fast.1 == textbook.1,
    }))
}

/// The steps of the command: its circle's, one turn, at the configured rate.
fn steps() -> anyhow::Result<u64> {
    let mut config = Config::default_config()?;
    config.trajectory.turns = 1.0;
    Ok(Scorer::new(circle(&config, 50e-6), config.control.period_s()).steps)
}

/// (instructions, the table's lines) of one run under callgrind.
fn count(
    program: &Path,
    textbook: bool,
    baseline: bool,
) -> anyhow::Result<Option<(u64, Vec<String>)>> {
    let mut cmd = Command::new("valgrind");
    cmd.args(["--tool=callgrind", "--callgrind-out-file=/dev/null"])
        .arg(program)
        .args(COMMAND)
        .stdin(Stdio::null());
    if textbook {
        cmd.arg("--textbook-truth");
    }
    if baseline {
        cmd.env("PANTO_ISA", BASELINE);
    } else {
        cmd.env_remove("PANTO_ISA");
    }
    let out = match cmd.output() {
        Ok(out) => out,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(anyhow::anyhow!("valgrind: {e}")),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(anyhow::anyhow!(
            "valgrind {} {}: {} ({})",
            program.display(),
            COMMAND.join(" "),
            out.status,
            stderr.lines().last().unwrap_or("")
        ));
    }
    let collected = collected(&stderr)
        .ok_or_else(|| anyhow::anyhow!("callgrind printed no instruction count: {stderr:?}"))?;
    let table = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.starts_with("d100um"))
        .map(str::to_string)
        .collect();
    Ok(Some((collected, table)))
}

/// The count of callgrind's `==pid== Collected : N` line.
fn collected(stderr: &str) -> Option<u64> {
    stderr
        .lines()
        .find_map(|l| l.split_once("Collected :"))
        .and_then(|(_, n)| n.trim().replace(',', "").parse().ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn callgrind_counts_are_read_and_steps_are_the_circles() {
        let stderr = "==12== Events    : Ir\n==12== Collected : 498959233\n==12==\n";
        assert_eq!(collected(stderr), Some(498_959_233));
        assert_eq!(collected("no count"), None);
        assert_eq!(steps().unwrap(), 25_001);
    }
}
