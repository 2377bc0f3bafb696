//! The `pantograph` binary as a user runs it: JSON output and one-line errors.

// Test helpers outside #[test] functions fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use serde_json::json;

fn pantograph(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pantograph"))
        .args(args)
        .output()
        .expect("run pantograph")
}

/// The shipped realtime configuration runs at 1 kHz with gains that pass the tuner's margin
/// (the 10 kHz gains of robot.toml do not, at that rate), and tracks in-process.
#[test]
fn the_shipped_realtime_configuration_is_1_khz_with_a_margin() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/realtime-1khz.toml");
    let config = panto_model::Config::load(std::path::Path::new(path)).unwrap();
    assert_eq!(config.control.rate_hz, 1000.0);
    let margin = panto_sim::tune::margin(&config.control, 4.0);
    assert!(margin >= 1.2, "margin {margin}");
    let out = pantograph(&[
        "experiment",
        "--config",
        path,
        "--cases",
        "task-dob",
        "--circles",
        "d100um",
        "--json",
        "--no-out",
    ]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let max = json["cases"][0]["max_um"].as_f64().unwrap();
    assert!(max < 2.0, "task-dob at 1 kHz in-process: {max} µm");
}

#[test]
fn schema_prints_every_message_or_one_by_name() {
    let out = pantograph(&["schema", "--list"]);
    assert!(out.status.success());
    let names = String::from_utf8_lossy(&out.stdout).to_string();
    assert_eq!(names.lines().count(), 18, "{names}");
    let all = pantograph(&["schema"]);
    let all: serde_json::Value = serde_json::from_slice(&all.stdout).unwrap();
    for name in names.lines() {
        assert!(all[name]["properties"]["header"].is_object(), "{name}");
    }
    let one = pantograph(&["schema", "TrajectoryRequest"]);
    let one: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
    assert_eq!(one, all["TrajectoryRequest"]);
    let bad = pantograph(&["schema", "Sensor"]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("no message \"Sensor\"; one of Sensors, Truth") && err.lines().count() == 1,
        "{err}"
    );
}

#[test]
fn experiment_json_has_the_documented_shape() {
    let out = pantograph(&[
        "experiment",
        "--no-out",
        "--json",
        "--cases",
        "joint-pd,task-dob",
        "--circles",
        "d100um,r50um",
        "--seed",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let cases = v["cases"].as_array().expect("cases array");
    let names: Vec<(&str, &str)> = cases
        .iter()
        .map(|c| {
            (
                c["case"].as_str().unwrap_or(""),
                c["circle"].as_str().unwrap_or(""),
            )
        })
        .collect();
    assert_eq!(
        names,
        [
            ("joint-pd", "d100um"),
            ("task-dob", "d100um"),
            ("joint-pd", "r50um"),
            ("task-dob", "r50um")
        ]
    );
    for c in cases {
        for field in ["rms_um", "max_um", "shape_rms_um", "shape_max_um"] {
            assert!(
                c[field].as_f64().is_some_and(f64::is_finite),
                "{field} in {c}"
            );
        }
        assert_eq!(c["seed"], 3);
    }
    assert!(cases[1]["max_um"].as_f64().unwrap_or(f64::NAN) <= 2.0);
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("figure written");
    assert!(
        bytes.len() > 10_000,
        "{}: a non-empty figure",
        path.display()
    );
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn table_lists_every_case_and_the_out_folder_has_a_recording_and_figure_each() {
    let dir = std::env::temp_dir().join(format!("pantograph-out-{}", std::process::id()));
    let out = pantograph(&[
        "experiment",
        "--circles",
        "d100um",
        "--turns",
        "1.2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for case in ["joint-pd", "joint-dob", "task-pd", "task-dob"] {
        assert!(text.contains(case), "{case} missing from\n{text}");
        assert_eq!(
            png_size(&dir.join(format!("d100um-{case}.png"))),
            (900, 1200)
        );
        let recording = dir.join(format!("d100um-{case}.mcap"));
        assert!(text.contains(recording.to_str().unwrap()), "{text}");
        // Each in-process recording replays, like one made across processes.
        let replay = pantograph(&["replay", recording.to_str().unwrap()]);
        assert!(
            String::from_utf8_lossy(&replay.stdout).contains("identical bit for bit"),
            "{}",
            String::from_utf8_lossy(&replay.stderr)
        );
    }
    assert_eq!(
        png_size(&dir.join("d100um-joint-vs-task.png")),
        (1600, 1200)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn bad_config(edit: impl Fn(&str) -> String, expect: &str) {
    let dir = std::env::temp_dir().join(format!("pantograph-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(format!(
        "{}.toml",
        expect.replace(|c: char| !c.is_alphanumeric(), "_")
    ));
    std::fs::write(&path, edit(panto_model::params::DEFAULT_CONFIG_TOML)).expect("write config");
    let out = pantograph(&["experiment", "--config", path.to_str().unwrap_or_default()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted a config with {expect}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(expect), "{stderr:?} should name {expect}");
    assert!(out.stdout.is_empty());
}

#[test]
fn bad_configuration_is_one_line_naming_the_field() {
    bad_config(
        |t| t.replacen("l2_m = 0.040", "l2_m = -0.040", 1),
        "robot.links.l2_m",
    );
    bad_config(
        |t| t.replacen("kv_per_s = 492.0", "kv_per_s = nan", 1),
        "control.kv_per_s",
    );
    bad_config(|t| t.replacen("payload_kg = 0.003", "", 1), "payload_kg");
    bad_config(
        |t| t.replacen("center_m = [0.015, 0.065]", "center_m = [0.015, 0.2]", 1),
        "trajectory.center_m",
    );
    bad_config(|t| t.replacen("psd_noise_m", "psd_nois_m", 1), "psd_nois_m");
}

#[test]
fn missing_file_and_unstable_rate_are_refused() {
    let out = pantograph(&["experiment", "--config", "/nonexistent/robot.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/robot.toml"));
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/paper-gains.toml");
    let out = pantograph(&[
        "experiment",
        "--config",
        paper,
        "--rate",
        "1kHz",
        "--cases",
        "task-dob",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("control.rate_hz"));
}

#[test]
fn tolerance_json_compares_joint_and_task() {
    let out = pantograph(&["tolerance", "--samples", "4", "--turns", "1.2", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let cases = v["cases"].as_array().expect("cases");
    assert_eq!(cases[0]["case"], "joint-dob");
    assert_eq!(cases[1]["case"], "task-dob");
    let median = |i: usize| cases[i]["rms"]["median_um"].as_f64().unwrap_or(f64::NAN);
    assert!(
        median(0) > 20.0 * median(1),
        "joint {} vs task {}",
        median(0),
        median(1)
    );
}

/// The shipped manifests pass `up --check` as a user installs them: the insecure one as it
/// is, the secured one once `pantograph certs` wrote its certificates (each machine has its
/// own `certs/` beside the manifest; here robot-pc's).
#[test]
fn the_shipped_manifests_pass_the_check() {
    let deploy = format!("{}/../deploy", env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("panto-cli-shipped-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let status = std::process::Command::new("cp")
        .args(["-r", &deploy])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(status.success());
    let secure = dir.join("three-hosts.toml").display().to_string();
    let all = dir.join("certs-all").display().to_string();
    let out = pantograph(&["certs", "--manifest", &secure, "--out", &all]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let status = std::process::Command::new("cp")
        .arg("-r")
        .arg(dir.join("certs-all/robot-pc"))
        .arg(dir.join("certs"))
        .status()
        .unwrap();
    assert!(status.success());
    for manifest in ["three-hosts-insecure.toml", "three-hosts.toml"] {
        let path = dir.join(manifest).display().to_string();
        let out = pantograph(&["up", "--manifest", &path, "--check"]);
        assert!(
            out.status.success(),
            "{manifest}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("robot-pc") && text.contains("zenohd, plant-sim, controller"),
            "{text}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// deploy/zenoh/acl/router.json5 is what `pantograph acl` writes for deploy/three-hosts.toml:
/// the shipped rules cannot drift from the shipped manifest.
#[test]
fn the_shipped_access_control_is_the_generated_one() {
    let deploy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pantograph"))
        .args([
            "acl",
            "--manifest",
            "three-hosts.toml",
            "--router-config",
            "zenoh/tls/router.json5",
        ])
        .current_dir(&deploy)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shipped = std::fs::read_to_string(deploy.join("zenoh/acl/router.json5")).unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout) == shipped,
        "deploy/zenoh/acl/router.json5 is stale: regenerate it with `pantograph acl --manifest three-hosts.toml --router-config zenoh/tls/router.json5 > zenoh/acl/router.json5` in deploy/"
    );
}

#[test]
fn a_bad_manifest_gives_one_line_per_problem_and_starts_nothing() {
    let dir = std::env::temp_dir().join(format!("panto-cli-manifest-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = |name: &str, nodes: &str| {
        let path = dir.join(name);
        std::fs::write(
            &path,
            format!(
                r#"robot = "r0"
[hosts.a]
nodes = {nodes}
connect = ["tcp/10.0.0.1:notaport"]
zenoh = "missing.json5"
[hosts.b]
nodes = ["plant-sim", "observer", "controller"]
connect = ["tcp/10.0.0.1:7447"]
"#
            ),
        )
        .unwrap();
        path.display().to_string()
    };
    // A name that is no program does not parse: refused alone, naming the field.
    let typo = bad("typo.toml", r#"["plant-sim", "controler"]"#);
    // The rest are found together.
    let problems = bad("bad.toml", r#"["plant-sim"]"#);
    let cases: [(&str, &[&str]); 2] = [
        (
            &typo,
            &["typo.toml: hosts.a.nodes: unknown node \"controler\"; one of zenohd, plant-sim, observer, controller"],
        ),
        (
            &problems,
            &[
                "hosts.a.connect: bad endpoint \"tcp/10.0.0.1:notaport\"",
                "hosts.a.zenoh:",
                "hosts.b.nodes: duplicate node \"plant-sim\", also on host \"a\"",
            ],
        ),
    ];
    // --check, and a launch attempt: both refuse with the same lines.
    for (path, needles) in cases {
        for args in [vec!["--check"], vec!["--host", "a"]] {
            let mut all = vec!["up", "--manifest", path];
            all.extend(args);
            let out = pantograph(&all);
            assert!(!out.status.success());
            let err = String::from_utf8_lossy(&out.stderr);
            for needle in needles {
                assert!(err.contains(needle), "{needle} missing in:\n{err}");
            }
            assert!(err.lines().all(|l| l.len() < 300), "{err}");
        }
    }
}

/// A tiny tune writes a configuration that `experiment` accepts and that tracks better than
/// the shipped gains on the same circle; the JSON names what was tried.
#[test]
fn tune_writes_a_configuration_experiment_accepts() {
    let dir = std::env::temp_dir().join(format!("pantograph-tune-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tuned = dir.join("tuned.toml");
    // From the paper's gains: a tiny budget beats them (the shipped ones are tuned already).
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/paper-gains.toml");
    let out = pantograph(&[
        "tune",
        "--config",
        paper,
        "--budget",
        "4",
        "--robots",
        "2",
        "--circles",
        "d100um",
        "--turns",
        "1.2",
        "--json",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let report = &report["tune"];
    assert_eq!(report["tried"].as_array().map(Vec::len), Some(4));
    assert!(
        report["chosen"]["margin"].as_f64().unwrap() >= 1.2,
        "{report}"
    );
    let max = |config: Option<&str>| {
        let mut args = vec![
            "experiment",
            "--no-out",
            "--json",
            "--cases",
            "task-dob",
            "--circles",
            "d100um",
            "--turns",
            "1.2",
            "--config",
        ];
        args.push(config.unwrap_or(paper));
        let out = pantograph(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["cases"][0]["max_um"].as_f64().unwrap()
    };
    let (shipped, with_tuned) = (max(None), max(tuned.to_str()));
    assert!(
        with_tuned < shipped,
        "tuned {with_tuned} µm, paper's gains {shipped} µm"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tune_refuses_bad_options_in_one_line() {
    for (args, field) in [
        (vec!["tune", "--margin", "0.5"], "--margin"),
        (vec!["tune", "--turns", "1"], "--turns"),
        (vec!["tune", "--delays", "5..2"], "5..2"),
    ] {
        let out = pantograph(&args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{args:?}: {err}");
    }
}

#[test]
fn a_client_pointed_where_nothing_listens_says_so_in_one_line() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let out = pantograph(&["status", "--connect", &endpoint]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains(&format!("nothing answers at {endpoint}"))
            && stderr.contains("pantograph up --listen")
            && !stderr.contains(".rs:"),
        "{stderr}"
    );
}

/// A realtime rate no machine holds over the bus (a 5 µs period) is refused before any node
/// starts, with the rate this one holds.
#[test]
fn up_refuses_a_realtime_rate_the_machine_cannot_hold() {
    let dir = std::env::temp_dir().join(format!("panto-probe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("fast.toml");
    let text =
        panto_model::params::DEFAULT_CONFIG_TOML.replace("rate_hz = 10000.0", "rate_hz = 200000.0");
    assert!(text.contains("rate_hz = 200000.0"));
    std::fs::write(&config, text).unwrap();
    let started = std::time::Instant::now();
    let out = pantograph(&[
        "up",
        "--stepping",
        "realtime",
        "--config",
        config.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("realtime at 200000 Hz") && stderr.contains("holds about"),
        "{stderr}"
    );
    assert!(
        out.stdout.is_empty(),
        "nothing started: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(started.elapsed() < std::time::Duration::from_secs(30));
    let _ = std::fs::remove_dir_all(&dir);
}

/// An agent asked to serve over plain TCP refuses to start, saying why, unless told
/// `--insecure`; it refuses a non-network endpoint for its nodes either way.
#[test]
fn an_agent_without_tls_refuses_to_serve_unless_told_insecure() {
    let out = pantograph(&["agent", "--host", "a", "--connect", "tcp/127.0.0.1:9"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("refusing to serve without mutual TLS")
            && err.contains("tcp/127.0.0.1:9 is neither tls/ nor quic/")
            && err.contains("--insecure")
            && err.lines().count() == 1,
        "{err}"
    );
    let out = pantograph(&[
        "agent",
        "--host",
        "a",
        "--insecure",
        "--connect",
        "unixsock-stream//tmp/panto-victim",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("a deployment's endpoints are tcp, tls, quic"),
        "{err}"
    );
}

/// The kit against an endpoint where nothing listens: within its wait it says so, reports
/// every obligation of the role as failed (not checked), and exits non-zero.
#[test]
fn conformance_against_nothing_reports_every_obligation_not_checked() {
    let endpoint = panto_runtime::process::free_endpoint().unwrap();
    let out = pantograph(&[
        "conformance",
        "--role",
        "plant",
        "--connect",
        &endpoint,
        "--wait",
        "300ms",
        "--json",
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("not conformant: liveliness, stats, reset"),
        "{stderr}"
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (&report["role"], &report["stepping"]),
        (&json!("plant"), &json!("lockstep"))
    );
    let obligations = report["obligations"].as_array().unwrap();
    let ids: Vec<&str> = obligations
        .iter()
        .filter_map(|o| o["id"].as_str())
        .collect();
    assert_eq!(
        ids,
        [
            "liveliness",
            "stats",
            "reset",
            "answer",
            "encoding",
            "stale-run",
            "wrong-version",
            "malformed",
            "reset-refusals",
            "step-timeout",
            "readiness"
        ]
    );
    assert!(obligations
        .iter()
        .all(|o| o["passed"] == false && o["clause"].is_string()));
    assert!(obligations[0]["detail"]
        .as_str()
        .unwrap()
        .contains("nothing answered"));
}
