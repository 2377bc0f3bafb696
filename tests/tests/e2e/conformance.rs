//! The conformance kit against one node started alone, as a user runs it: the project's three
//! nodes pass in lockstep and realtime; the Python plant (examples/python/panto_plant.py)
//! passes, and each of its `--break` variants fails naming the obligation it breaks; the
//! Python plant under `up --external plant` closes the loop with the Rust controller and
//! observer.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use panto_e2e::{binary, deploy_dir, pantograph, spawn_lines, wait_line, Reaped};
use panto_runtime::process::free_endpoint;

/// The kit's report on `role` against what listens at `endpoint`: (exit code 0, the JSON).
fn kit(role: &str, stepping: &str, config: &Path, endpoint: &str) -> (bool, serde_json::Value) {
    let config = config.to_string_lossy();
    let out = pantograph(
        &[
            "conformance",
            "--role",
            role,
            "--stepping",
            stepping,
            "--config",
            &config,
            "--connect",
            endpoint,
            "--wait",
            "30s",
            "--json",
        ],
        Duration::from_secs(90),
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.success(), report)
}

/// `pantograph node <program>` alone, listening on a free endpoint.
fn node_alone(program: &str, stepping: &str, config: &Path) -> (Reaped, String) {
    let endpoint = free_endpoint().unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(binary("pantograph"))
        .args(["node", program, "--robot", "r0", "--stepping", stepping])
        .arg("--config")
        .arg(config)
        .args(["--listen", &endpoint])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{program}: {e}"));
    (Reaped::new(child), endpoint)
}

fn python_plant() -> PathBuf {
    deploy_dir().join("../examples/python/panto_plant.py")
}

/// The Python plant with `flags`, listening on a free endpoint (or connecting, with
/// `--connect` in `flags`).
fn start_python_plant(config: &Path, flags: &[&str]) -> Reaped {
    let child = Command::new("python3")
        .arg(python_plant())
        .arg("--config")
        .arg(config)
        .args(flags)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("python3: {e}"));
    Reaped::new(child)
}

fn failed(report: &serde_json::Value) -> Vec<String> {
    report["obligations"]
        .as_array()
        .unwrap_or_else(|| panic!("no obligations: {report}"))
        .iter()
        .filter(|o| o["passed"] == false)
        .map(|o| o["id"].as_str().unwrap_or_default().to_string())
        .collect()
}

/// Every obligation passed, and the report has the documented shape.
fn assert_conformant(what: &str, passed: bool, report: &serde_json::Value) {
    assert!(passed && failed(report).is_empty(), "{what}: {report:#}");
    for o in report["obligations"].as_array().unwrap_or(&vec![]) {
        assert!(
            o["id"].is_string() && o["clause"].is_string() && o["detail"].is_string(),
            "{what}: {o}"
        );
    }
}

fn has_python_zenoh() -> bool {
    panto_e2e::python_has(
        "zenoh",
        "PANTOGRAPH_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    )
}

#[test]
fn the_kit_passes_against_each_project_node_in_lockstep() {
    let _guard = panto_e2e::side_by_side();
    let config = deploy_dir().join("robot.toml");
    for (program, role, obligations) in [
        ("plant-sim", "plant", 11),
        ("observer", "observer", 9),
        ("controller", "controller", 10),
    ] {
        let (_node, endpoint) = node_alone(program, "lockstep", &config);
        let (passed, report) = kit(role, "lockstep", &config, &endpoint);
        assert_conformant(program, passed, &report);
        assert_eq!(
            (&report["role"], &report["stepping"]),
            (&serde_json::json!(role), &serde_json::json!("lockstep"))
        );
        assert_eq!(
            report["obligations"].as_array().map(Vec::len),
            Some(obligations)
        );
    }
}

#[test]
fn the_kit_passes_against_each_project_node_in_realtime_at_1_khz() {
    let _guard = panto_e2e::alone();
    let config = deploy_dir().join("realtime-1khz.toml");
    for (program, role) in [
        ("plant-sim", "plant"),
        ("observer", "observer"),
        ("controller", "controller"),
    ] {
        let (_node, endpoint) = node_alone(program, "realtime", &config);
        let (passed, report) = kit(role, "realtime", &config, &endpoint);
        assert_conformant(program, passed, &report);
        let none = vec![];
        let ids: Vec<&str> = report["obligations"]
            .as_array()
            .unwrap_or(&none)
            .iter()
            .filter_map(|o| o["id"].as_str())
            .collect();
        if role == "plant" {
            assert!(ids.contains(&"watchdog"), "{ids:?}");
        }
    }
}

/// The Python plant passes; each `--break` fails the obligation it breaks (and the kit exits
/// non-zero), the four run side by side.
#[test]
fn the_python_plant_passes_the_kit_and_each_break_fails_naming_its_obligation() {
    if !has_python_zenoh() {
        return;
    }
    let _guard = panto_e2e::side_by_side();
    let config = deploy_dir().join("robot.toml");
    let runs: Vec<_> = [None, Some("reset"), Some("late"), Some("version")]
        .into_iter()
        .map(|broken| {
            let config = config.clone();
            std::thread::spawn(move || {
                let endpoint = free_endpoint().unwrap_or_else(|e| panic!("{e}"));
                let mut flags = vec!["--listen", endpoint.as_str()];
                if let Some(b) = broken {
                    flags.extend(["--break", b]);
                }
                let _plant = start_python_plant(&config, &flags);
                (broken, kit("plant", "lockstep", &config, &endpoint))
            })
        })
        .collect();
    for run in runs {
        let (broken, (passed, report)) = run.join().unwrap_or_else(|_| panic!("a kit run"));
        let Some(broken) = broken else {
            assert_conformant("the Python plant", passed, &report);
            continue;
        };
        let failed = failed(&report);
        assert!(!passed, "--break {broken} passed: {report:#}");
        // The obligation each variant breaks, first among those that failed.
        let expected = match broken {
            "reset" => "reset",
            "late" => "stale-run",
            _ => "stats",
        };
        assert_eq!(
            failed.first().map(String::as_str),
            Some(expected),
            "--break {broken}: {report:#}"
        );
        if broken == "late" {
            assert_eq!(failed, ["stale-run"], "{report:#}");
        }
    }
}

/// The paper's point across languages: the Rust controller's model is not the Python plant,
/// and task space with the DOB tracks a 100 µm circle within 2 µm on the Python plant's own
/// truth, while joint space on the same plant is off by tens of µm or more.
#[test]
fn the_python_plant_under_up_external_tracks_a_task_dob_circle_within_2_um() {
    if !has_python_zenoh() {
        return;
    }
    let _guard = panto_e2e::side_by_side();
    let config = deploy_dir().join("robot.toml");
    let endpoint = free_endpoint().unwrap_or_else(|e| panic!("{e}"));
    let (_up, lines) = spawn_lines(
        Command::new(binary("pantograph"))
            .args([
                "up",
                "--listen",
                &endpoint,
                "--external",
                "plant",
                "--config",
            ])
            .arg(&config),
    );
    wait_line(
        &lines,
        "up's wait for the plant",
        Duration::from_secs(30),
        |l| l.contains("waiting up to") && l.contains("external plant"),
    );
    let _plant = start_python_plant(&config, &["--connect", &endpoint]);
    let mut external = false;
    wait_line(&lines, "up's ready line", Duration::from_secs(60), |l| {
        external |= l.contains("plant") && l.contains("external");
        l.starts_with("connect with:")
    });
    assert!(external, "up lists the plant as external");
    let circle = |measurement: &str| {
        let out = pantograph(
            &["mode", measurement, "--connect", &endpoint],
            Duration::from_secs(30),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let out = pantograph(
            &[
                "circle",
                "--connect",
                &endpoint,
                "--diameter",
                "100um",
                "--period",
                "1s",
                "--turns",
                "1",
                "--ramp",
                "0.25s",
                "--wait",
                "--json",
            ],
            Duration::from_secs(120),
        );
        let v = panto_e2e::json_of(&out);
        let case = &v["cases"][0];
        (
            case["case"].as_str().unwrap_or_default().to_string(),
            case["max_um"].as_f64().unwrap_or(f64::NAN),
        )
    };
    let (case, task) = circle("task");
    assert_eq!(case, "task-dob");
    assert!(
        task <= 2.0,
        "task-dob on the Python plant: max {task:.2} µm"
    );
    let (case, joint) = circle("joint");
    assert_eq!(case, "joint-dob");
    assert!(
        joint >= 20.0,
        "joint space on the Python plant: max {joint:.1} µm (task space {task:.2} µm)"
    );
    // The Python client, from the document alone: a circle commanded, estimates followed.
    let client = Command::new("python3")
        .arg(deploy_dir().join("../examples/python/panto_client.py"))
        .args([
            "--connect",
            &endpoint,
            "--count",
            "20",
            "--period-s",
            "1",
            "--ramp-s",
            "0.25",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("python3: {e}"));
    let out = panto_e2e::wait_output(client, Duration::from_secs(60));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let last: serde_json::Value = text
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no outcome line: {text}"));
    assert_eq!(
        last,
        serde_json::json!({"accepted": true, "estimates": 20, "motion": "moving"})
    );
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap_or("")).unwrap();
    assert_eq!(
        first["header"]["version"],
        panto_protocol::PROTOCOL_VERSION,
        "{first}"
    );
}
