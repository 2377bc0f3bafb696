//! End-to-end tests: plant-sim, observer, controller and pantograph as separate processes on
//! loopback (free ports chosen at run time), lockstep for every closed-loop assertion.
//! Each test starts its own set of nodes, so lockstep tests run side by side.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use panto_controller::Case;
use panto_e2e::{
    bin_dir, config_file, json_of, pantograph, process_exists, start_up, start_up_with,
};
use panto_protocol::{Node, Stepping};
use panto_sim::experiment::{run_case_with, CircleSpec};
use panto_supervisor::client::Client;
use panto_supervisor::distributed::run_case;
use panto_supervisor::launcher::{free_endpoint, LaunchOptions, NodeSet};

/// Nodes started through the library launcher, with a client listening on the hub.
fn start_nodes(config: &std::path::Path) -> (Client, NodeSet) {
    let hub = free_endpoint().unwrap();
    let options = panto_bus_options(&hub);
    let client = Client::connect(&options, "r0").unwrap();
    let nodes = NodeSet::launch(&LaunchOptions {
        programs: panto_supervisor::launcher::Programs::Binaries(bin_dir()),
        robot: "r0".into(),
        stepping: Stepping::Lockstep,
        config: Some(config.to_path_buf()),
        zenoh: None,
        hub,
        transport: Default::default(),
        plant_args: vec![],
        controller_args: vec![],
        observer_args: vec![],
        external: vec![],
    })
    .unwrap();
    client
        .wait_alive(&Node::ALL, Duration::from_secs(20))
        .unwrap();
    (client, nodes)
}

fn panto_bus_options(hub: &str) -> panto_supervisor::client::BusOptions {
    panto_supervisor::client::BusOptions {
        mode: Some("router".into()),
        listen: vec![hub.to_string()],
        ..Default::default()
    }
}

/// Every true position of an in-process run, for comparison.
fn in_process_positions(
    config: &panto_model::Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
) -> (Vec<[f64; 2]>, f64) {
    let mut positions = Vec::new();
    let result = run_case_with(config, case, spec, seed, |s| {
        positions.push(s.truth.position_m)
    })
    .unwrap();
    (positions, result.error.max_um)
}

fn bits(p: &[[f64; 2]]) -> Vec<u64> {
    p.iter().flat_map(|xy| xy.map(f64::to_bits)).collect()
}

#[test]
fn lockstep_across_processes_is_bit_identical_to_in_process() {
    let _guard = panto_e2e::side_by_side();
    for delay in [1u32, 0] {
        let (mut config, path) = config_file(&format!("bits-d{delay}"), 1.0);
        config.control.estimate_delay_steps = delay;
        std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
        let (client, mut nodes) = start_nodes(&path);
        let spec: CircleSpec = "d100um".parse().unwrap();
        let mut remote = Vec::new();
        let result = run_case(
            &client,
            &config,
            Case::TaskDob,
            &spec,
            5,
            Some(&mut remote),
            &mut |_, _| {},
        )
        .unwrap();
        let (local, local_max) = in_process_positions(&config, Case::TaskDob, &spec, 5);
        assert_eq!(remote.len(), local.len(), "d = {delay}");
        assert!(
            bits(&remote) == bits(&local),
            "d = {delay}: trajectories differ"
        );
        assert_eq!(result.error.max_um.to_bits(), local_max.to_bits());
        assert!(
            result.error.max_um <= 2.0,
            "d = {delay}: max {:.3} µm",
            result.error.max_um
        );
        if delay == 1 {
            a_path_across_processes_is_bit_identical_to_in_process(&client, &config);
        }
        assert_eq!(nodes.shutdown(Duration::from_secs(5)), Vec::<String>::new());
    }
}

/// A 2 mm square with blended corners, an approach move to its corner first: uploaded,
/// checked by the controller, followed bit for bit as in-process.
fn a_path_across_processes_is_bit_identical_to_in_process(
    client: &Client,
    config: &panto_model::Config,
) {
    let c = nalgebra::Vector2::new(0.015, 0.065);
    let program = panto_path::shapes::square(c, 0.002, 0.2e-3);
    let path = std::sync::Arc::new(panto_sim::paths::settled(config, program, c).unwrap());
    assert!(path.points.iter().any(|p| p.rapid));
    let mut remote = Vec::new();
    let result = panto_supervisor::distributed::run_path_case(
        client,
        config,
        Case::TaskDob,
        "square",
        &path,
        5,
        Some(&mut remote),
        &mut |_, _| {},
    )
    .unwrap();
    let mut local = Vec::new();
    let in_process =
        panto_sim::paths::run_path_with(config, Case::TaskDob, "square", &path, 5, |r, _| {
            local.push(r.truth.position_m)
        })
        .unwrap();
    assert_eq!(remote.len(), local.len());
    assert!(bits(&remote) == bits(&local), "the path runs differ");
    assert_eq!(result, in_process);
    assert!(result.feed.max_um <= 1.5, "{result:?}");
}

#[test]
fn sigterm_stops_every_node_and_leaves_no_process() {
    let _guard = panto_e2e::side_by_side();
    let (_, path) = config_file("sigterm", 1.0);
    let (_client, mut nodes) = start_nodes(&path);
    let pids = nodes.pids();
    assert_eq!(pids.len(), 3);
    // shutdown() sends SIGTERM and only kills what is still running after the grace period.
    let killed = nodes.shutdown(Duration::from_secs(5));
    assert!(killed.is_empty(), "needed SIGKILL: {killed:?}");
    for (name, pid) in pids {
        assert!(!process_exists(pid), "{name} (pid {pid}) still running");
    }
}

#[test]
fn cli_drives_the_nodes_and_sigterm_to_up_leaves_nothing() {
    let _guard = panto_e2e::side_by_side();
    let (_, path) = config_file("cli", 1.5);
    let (mut up, ep, pids) = start_up(&path);
    let t = Duration::from_secs(60);

    let status = json_of(&pantograph(&["status", "--json", "--connect", &ep], t));
    let alive: Vec<&str> = status["alive"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    // In start order, as the status table lists them.
    assert_eq!(alive, ["plant", "observer", "controller"], "{status}");
    assert_eq!(status["stats"].as_array().unwrap().len(), 3);

    // An invalid circle is refused with the field and the reason, and nothing moves.
    let out = pantograph(
        &[
            "circle",
            "--diameter",
            "100um",
            "--center",
            "15mm,200mm",
            "--connect",
            &ep,
        ],
        t,
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("center_m") && stderr.contains("out of reach"),
        "{stderr}"
    );
    let near = pantograph(
        &[
            "circle",
            "--diameter",
            "4mm",
            "--center",
            "15mm,77mm",
            "--connect",
            &ep,
        ],
        t,
    );
    assert!(!near.status.success());
    assert!(
        String::from_utf8_lossy(&near.stderr).contains("singularity"),
        "{}",
        String::from_utf8_lossy(&near.stderr)
    );
    let status = json_of(&pantograph(&["status", "--json", "--connect", &ep], t));
    assert_eq!(status["controller"]["motion"], "stopped", "{status}");

    // A circle in task mode with DOB tracks within the in-process margins.
    let out = pantograph(
        &[
            "circle",
            "--diameter",
            "100um",
            "--center",
            "15mm,65mm",
            "--period",
            "2s",
            "--turns",
            "0.75",
            "--wait",
            "--json",
            "--connect",
            &ep,
        ],
        Duration::from_secs(120),
    );
    let result = json_of(&out);
    let case = &result["cases"][0];
    assert_eq!(case["case"], "task-dob");
    let max = case["max_um"].as_f64().unwrap();
    assert!(max <= 2.0, "max error across processes {max} µm");

    // From where the circle ended: a move, waited for and scored; then a path file (an
    // approach to its start first), paused as soon as it runs and resumed; `status` follows it
    // to its end, at its last CSV line.
    let out = pantograph(
        &[
            "move",
            "--to",
            "16mm,66mm",
            "--wait",
            "--json",
            "--connect",
            &ep,
        ],
        Duration::from_secs(120),
    );
    let moved = &json_of(&out)["paths"][0];
    assert_eq!(moved["case"], "task-dob", "{moved}");
    let max = moved["feed"]["max_um"].as_f64().unwrap();
    assert!(max <= 1.5, "max error along the move {max} µm");
    let square = panto_e2e::deploy_dir().join("../examples/paths/square.csv");
    let started = json_of(&pantograph(
        &["path", square.to_str().unwrap(), "--json", "--connect", &ep],
        t,
    ));
    assert!(started["duration_s"].as_f64().unwrap() > 3.0, "{started}");
    let status = |ep: &str| json_of(&pantograph(&["status", "--json", "--connect", ep], t));
    let pause = pantograph(&["pause", "--connect", &ep], t);
    assert!(
        pause.status.success(),
        "{}",
        String::from_utf8_lossy(&pause.stderr)
    );
    // At rest on the path: the same point twice, paused, not at its end.
    let mut last = serde_json::Value::Null;
    let held = panto_runtime::process::wait_until(Duration::from_secs(30), || {
        let c = status(&ep)["controller"].clone();
        let same = c["position_m"] == last["position_m"];
        last = c.clone();
        (c["paused"] == true && c["motion"] == "moving" && same).then_some(c)
    })
    .expect("the path paused at rest");
    let at = held["trajectory_time_s"].as_f64().unwrap();
    assert!(
        at < held["trajectory_duration_s"].as_f64().unwrap(),
        "{held}"
    );
    let resume = pantograph(&["resume", "--connect", &ep], t);
    assert!(
        resume.status.success(),
        "{}",
        String::from_utf8_lossy(&resume.stderr)
    );
    let done = panto_runtime::process::wait_until(Duration::from_secs(60), || {
        let c = status(&ep)["controller"].clone();
        (c["motion"] == "done").then_some(c)
    })
    .expect("the path ran to its end");
    assert_eq!(
        (done["line"].clone(), done["paused"].clone()),
        (7.into(), false.into()),
        "{done}"
    );
    let end: Vec<f64> = serde_json::from_value(done["position_m"].clone()).unwrap();
    assert!(
        (end[0] - 0.010).abs() < 1e-12 && (end[1] - 0.060).abs() < 1e-12,
        "{done}"
    );
    // A feed change with no path moving is refused, in one line.
    let late = pantograph(&["override", "50%", "--connect", &ep], t);
    assert!(!late.status.success());
    assert!(String::from_utf8_lossy(&late.stderr).contains("no path is moving"));

    let estimate = json_of(&pantograph(&["estimate", "--json", "--connect", &ep], t));
    assert_eq!(estimate["valid"], true, "{estimate}");
    for field in ["joint_disturbance_nm", "task_disturbance_n"] {
        let v = estimate[field].as_array().unwrap();
        assert!(
            v.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
            "{estimate}"
        );
    }

    // SIGTERM to `up` stops every node.
    kill(Pid::from_raw(up.id() as i32), Signal::SIGTERM).unwrap();
    let status = up.wait_exit(Duration::from_secs(15));
    assert!(
        status.is_some_and(|s| s.success()),
        "pantograph up did not stop cleanly on SIGTERM: {status:?}"
    );
    for pid in pids {
        assert!(!process_exists(pid), "node pid {pid} left behind");
    }
}

const PYTHON_GET: &str = r#"
import json, sys, zenoh
endpoint = sys.argv[1]
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
session = zenoh.open(conf)
# A stream sample and a postcard reply name their message and protocol version.
sensors = session.declare_subscriber("panto/r0/plant/sensors")
def first(replies):
    return next((r.ok for r in replies if r.ok is not None), None)
for attempt in range(50):
    estimate = first(session.get("panto/r0/observer/estimate?format=json", timeout=2.0))
    if estimate is not None:
        break
else:
    sys.exit("no estimate reply")
postcard = first(session.get("panto/r0/observer/estimate", timeout=2.0))
sample = sensors.recv()
print(json.dumps({
    "estimate": json.loads(estimate.payload.to_string()),
    "json_encoding": str(estimate.encoding),
    "reply_encoding": str(postcard.encoding) if postcard is not None else None,
    "stream_encoding": str(sample.encoding),
}))
session.close()
"#;

#[test]
fn a_standard_python_zenoh_client_reads_the_estimate_as_json() {
    if !panto_e2e::python_has(
        "zenoh",
        "PANTOGRAPH_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    ) {
        return;
    }
    let _guard = panto_e2e::side_by_side();
    let (_, path) = config_file("python", 1.0);
    let (_up, ep, _) = start_up(&path);
    // The observer publishes once the plant has published Sensors(0).
    let hold = pantograph(
        &["hold", "--at", "15mm,65mm", "--connect", &ep],
        Duration::from_secs(30),
    );
    assert!(
        hold.status.success(),
        "{}",
        String::from_utf8_lossy(&hold.stderr)
    );
    let child = Command::new("python3")
        .args(["-c", PYTHON_GET, &ep])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = panto_e2e::wait_output(child, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "python: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["json_encoding"], "application/json");
    assert_eq!(
        got["reply_encoding"],
        "application/octet-stream;Estimate;protocol=7"
    );
    assert_eq!(
        got["stream_encoding"],
        "application/octet-stream;Sensors;protocol=7"
    );
    let estimate = &got["estimate"];
    assert_eq!(
        estimate["header"]["version"],
        panto_protocol::PROTOCOL_VERSION
    );
    let v = estimate["task_disturbance_n"].as_array().unwrap();
    assert!(
        v.len() == 2 && v.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
        "{estimate}"
    );
    let _ = pantograph(&["stop", "--connect", &ep], Duration::from_secs(30));
}

#[test]
fn realtime_mode_ticks_on_deadlines_and_tracks() {
    let _guard = panto_e2e::alone();
    // The shipped 1 kHz configuration. Timing is not asserted here (speed belongs in
    // benchmarks): only that the mode works, tracks and reports. --force: the start-up probe's
    // verdict on a CI machine busy with the rest of the suite is not what this test checks
    // (the probe has its own test, `up_refuses_a_realtime_rate_the_machine_cannot_hold`).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/realtime-1khz.toml");
    let (_up, ep, _) = start_up_with(&path, &["--stepping", "realtime", "--force"]);
    let t = Duration::from_secs(120);
    let out = pantograph(
        &[
            "circle",
            "--diameter",
            "100um",
            "--turns",
            "1.5",
            "--wait",
            "--json",
            "--connect",
            &ep,
        ],
        t,
    );
    let result = json_of(&out);
    assert_eq!(result["cases"][0]["case"], "task-dob", "{result}");
    let max = result["cases"][0]["max_um"].as_f64().unwrap();
    // 1.3 µm in-process at 1 kHz; across processes the loop's jitter adds to it (a period
    // without a fresh command brakes). Tracking, nowhere near the 45 µm of friction-bound PD.
    assert!(
        max.is_finite() && max < 100.0,
        "realtime task-dob max {max} µm"
    );
    let status = json_of(&pantograph(&["status", "--json", "--connect", &ep], t));
    let stats = status["stats"].as_array().unwrap();
    for node in ["plant", "controller", "observer"] {
        let s = stats.iter().find(|s| s["node"] == node).unwrap();
        assert_eq!(s["stepping"], "realtime", "{s}");
        assert!(s["steps"].as_u64().unwrap() > 1000, "{s}");
        assert!(s["overruns"].is_u64() && s["decode_errors"] == 0, "{s}");
    }
    let plant = stats.iter().find(|s| s["node"] == "plant").unwrap();
    assert!(
        plant["step_rate_hz"].as_f64().unwrap() > 0.0
            && plant["latency_p50_us"].as_f64().unwrap() > 0.0,
        "{plant}"
    );
    assert_eq!(status["controller"]["motion"], "done", "{status}");
}
