//! `pantograph view` against a client we did not write: Python's `websockets` speaking the
//! Foxglove WebSocket protocol (view_client.py), on a realtime stack.

use std::process::Command;
use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use panto_e2e::{
    binary, config_file, json_of, pantograph, spawn_lines, start_up_with, wait_line, wait_output,
};

const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/e2e/view_client.py");

/// Python's `websockets`, the client of these tests.
pub fn has_websockets() -> bool {
    panto_e2e::python_has(
        "websockets",
        "PANTOGRAPH_REQUIRE_PYTHON_WEBSOCKETS",
        "pip install websockets==15.0.1",
    )
}

/// Realtime, because a viewer pushing back would show there as steps the plant loses (in
/// lockstep the rate moves with the machine's load anyway); every sample (`--rate full`), so
/// that the stalled viewer's socket surely fills. The client starts the moment the view
/// prints its address: the line means ready.
#[test]
fn a_foxglove_client_sees_and_drives_a_realtime_robot_and_a_stalled_viewer_costs_no_steps() {
    if !has_websockets() {
        return;
    }
    let _guard = panto_e2e::alone();
    let (_, path) = config_file("view", 1.0);
    let config = panto_bench::realtime_config(1000.0).unwrap();
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let (_up, ep, _) = start_up_with(&path, &["--stepping", "realtime"]);
    let (mut view, lines) = spawn_lines(Command::new(binary("pantograph")).args([
        "view",
        "--listen",
        "127.0.0.1:0",
        "--rate",
        "full",
        "--connect",
        &ep,
    ]));
    let ready = wait_line(&lines, "the view's address", Duration::from_secs(30), |l| {
        l.starts_with("view: ws://")
    });
    let url = ready
        .split_whitespace()
        .nth(1)
        .unwrap_or_else(|| panic!("no address in {ready:?}"));

    let client = Command::new("python3")
        .args([CLIENT, url])
        .arg(binary("pantograph"))
        .arg(&ep)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_output(client, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "view client: {}{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("view client: {result}");

    // The safe gain the client set is what the controller runs, as `status` says.
    let status = json_of(&pantograph(
        &["status", "--json", "--connect", &ep],
        Duration::from_secs(30),
    ));
    let kp = status["config"]["kp_per_s2"].as_f64().unwrap();
    assert_eq!(kp, result["kp_per_s2"].as_f64().unwrap(), "{status}");

    // Ten seconds without reading cost the plant less than 5 % of its steps.
    let rate = result["stalled_rate_hz"].as_f64().unwrap();
    let baseline = result["reading_rate_hz"].as_f64().unwrap();
    assert!(
        (rate / baseline - 1.0).abs() < 0.05,
        "plant at {rate:.0} steps/s while the viewer stalled, {baseline:.0} while it read"
    );

    // The frames were lost in the bridge: the viewer's truth misses steps of the stall.
    let missed = result["stall_missed_steps"].as_i64().unwrap();
    assert!(
        missed > 1000,
        "the stalled viewer missed {missed} steps of truth"
    );

    // The bridge's own account: nothing lost before it, nothing malformed.
    kill(Pid::from_raw(view.id() as i32), Signal::SIGTERM).unwrap();
    let stats = wait_line(&lines, "the view's stats", Duration::from_secs(10), |l| {
        l.starts_with('{')
    });
    let stats: serde_json::Value = serde_json::from_str(&stats).unwrap();
    assert_eq!(stats["queue_dropped"], 0, "{stats}");
    assert_eq!(stats["malformed"], 0, "{stats}");
    let truth = &stats["channels"]["panto/r0/plant/truth"];
    let (sent, received) = (
        truth["sent"].as_u64().unwrap(),
        truth["received"].as_u64().unwrap(),
    );
    assert!(sent > 0 && sent <= received, "{truth}");
    assert!(view
        .wait_exit(Duration::from_secs(10))
        .is_some_and(|s| s.success()));
    let _ = pantograph(&["stop", "--connect", &ep], Duration::from_secs(30));
}
