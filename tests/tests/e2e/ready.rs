//! The readiness contract: `up`'s first line means every node answers through its endpoint.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::Duration;

use panto_e2e::{binary, config_file};

/// Fifty times in a row, as a user's script does it: start `up`, wait for its ready line,
/// and at once a standard Python zenoh client's first `get` of the estimate is answered and a
/// circle is accepted.
#[test]
fn fifty_times_in_a_row_the_first_requests_after_the_ready_line_are_answered() {
    if !panto_e2e::python_has(
        "zenoh",
        "PANTOGRAPH_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    ) {
        return;
    }
    let _guard = panto_e2e::side_by_side();
    let (_, config) = config_file("ready", 1.0);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/e2e/ready_client.py");
    let child = Command::new("python3")
        .arg(script)
        .arg(binary("pantograph"))
        .arg(&config)
        .arg("50")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = panto_e2e::wait_output(child, Duration::from_secs(400));
    assert!(
        out.status.success(),
        "python: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cycles = report["cycles"].as_array().unwrap();
    let failed: Vec<_> = cycles
        .iter()
        .filter(|c| c["estimate"].as_u64() != Some(1) || c["circle"] != true)
        .collect();
    assert!(failed.is_empty(), "failed cycles: {failed:#?}");
    assert_eq!(cycles.len(), 50, "{report}");
    let ready: Vec<f64> = cycles
        .iter()
        .filter_map(|c| c["ready_s"].as_f64())
        .collect();
    eprintln!(
        "50 cycles: ready after {:.2}..{:.2} s",
        ready.iter().copied().fold(f64::INFINITY, f64::min),
        ready.iter().copied().fold(0.0, f64::max)
    );
}
