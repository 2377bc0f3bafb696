//! `pantograph bench --quick --json`: every part runs on the real processes and reports the
//! shape the README documents. Speed targets are not asserted here (a test build on a shared
//! machine, short windows); they are the bench's own output, in the README from a release run.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use panto_e2e::pantograph;
use serde_json::Value;

fn number(v: &Value, path: &str) -> f64 {
    let mut cur = v;
    for key in path.split('.') {
        cur = &cur[key];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path} is not a number: {cur}"))
}

#[test]
fn quick_bench_reports_every_part_in_the_documented_shape() {
    let _guard = panto_e2e::alone();
    let out = pantograph(
        &["bench", "--quick", "--json", "--scale", "1,2"],
        Duration::from_secs(600),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench failed: {stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "not one JSON object ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    });

    // The floor: a ping-pong that really ran, with ordered percentiles.
    let floor = number(&report, "floor.round_trips_per_s");
    assert!(floor > 10.0, "floor {floor} round trips/s");
    let (p50, p99, max) = (
        number(&report, "floor.rtt_p50_us"),
        number(&report, "floor.rtt_p99_us"),
        number(&report, "floor.rtt_max_us"),
    );
    assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{p50} {p99} {max}");
    assert!(
        number(&report, "floor.request_bytes") > number(&report, "floor.reply_bytes"),
        "Sensors are larger than Commands"
    );
    let floor_rounds = report["floor"]["rounds"].as_array().unwrap();
    assert_eq!(floor_rounds.len(), 2, "--quick alternates two rounds");

    // Lockstep d = 1 and d = 0, each with its ratio to this run's floor.
    let lockstep = report["lockstep"].as_array().unwrap();
    let ds: Vec<f64> = lockstep.iter().map(|l| number(l, "d")).collect();
    assert_eq!(ds, [1.0, 0.0]);
    for l in lockstep {
        let steps = number(l, "steps_per_s");
        assert!(steps > 10.0, "{l}");
        // Medians of two rounds: the means of the rounds' figures and of their ratios.
        let rounds: Vec<f64> = l["rounds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(rounds.len(), 2, "{l}");
        assert!(
            (steps - 0.5 * (rounds[0] + rounds[1])).abs() < 1e-9 * steps,
            "{l}"
        );
        let floors: Vec<f64> = floor_rounds.iter().map(|v| v.as_f64().unwrap()).collect();
        let ratio = 0.5 * (rounds[0] / floors[0] + rounds[1] / floors[1]);
        assert!(
            (number(l, "ratio_to_floor") - ratio).abs() < 1e-9 * ratio,
            "{l}"
        );
        assert_eq!(
            number(l, "estimates_missing"),
            0.0,
            "the observer kept up: {l}"
        );
    }

    // Realtime: 1 kHz without and with the [realtime] options, then the ladder, each beside
    // the machine's own timer floor.
    let realtime = report["realtime"].as_array().unwrap();
    let rates: Vec<f64> = realtime.iter().map(|r| number(r, "rate_hz")).collect();
    assert_eq!(rates, [1000.0, 1000.0, 2000.0, 5000.0, 10_000.0, 20_000.0]);
    assert_eq!(realtime[0]["options"]["fifo_priority"], Value::Null);
    // What the second run got, or why not, is in its report (granted here as root).
    let with = &realtime[1]["options"];
    assert!(
        with["fifo_priority"] == 50 || with["refused"].to_string().contains("SCHED_FIFO 50"),
        "{with}"
    );
    for r in realtime {
        let f = number(r, "overrun_fraction");
        assert!((0.0..=1.0).contains(&f), "{r}");
        assert!(
            (0.0..=1.0).contains(&number(r, "timer_overrun_fraction")),
            "{r}"
        );
        assert!(number(r, "steps") > 0.0, "{r}");
        let (p50, p99, max) = (
            number(r, "latency_p50_us"),
            number(r, "latency_p99_us"),
            number(r, "latency_max_us"),
        );
        assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{r}");
        assert!(
            number(r, "estimate_age_p50_us") <= number(r, "estimate_age_p99_us"),
            "{r}"
        );
        let sustained = r["sustained"].as_bool().unwrap();
        assert_eq!(
            sustained,
            f < 1e-3 && number(r, "watchdog_trips") == 0.0,
            "{r}"
        );
    }
    let highest = realtime
        .iter()
        .filter(|r| r["sustained"] == Value::Bool(true) && r["options"]["fifo_priority"].is_null())
        .map(|r| number(r, "rate_hz"))
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
    assert_eq!(report["highest_sustained_hz"].as_f64(), highest);

    // In-process: the paper's four cases.
    let cases: Vec<&str> = report["in_process"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            assert!(number(c, "steps_per_s") > 100.0, "{c}");
            c["case"].as_str().unwrap()
        })
        .collect();
    assert_eq!(cases, ["joint-pd", "joint-dob", "task-pd", "task-dob"]);

    // One host: lockstep d = 1 on TCP and on Unix sockets, then, with two CPUs or more to use
    // (CI has two), both with the nodes placed on CPUs; each with its own floor, in the same
    // rounds; TCP's entry is the lockstep part's d = 1.
    let hosts = report["one_host"].as_array().unwrap();
    let setups: Vec<(&str, bool)> = hosts
        .iter()
        .map(|h| (h["transport"].as_str().unwrap(), h["placement"].is_string()))
        .collect();
    let mut expected = vec![("tcp", false), ("unix", false)];
    if panto_runtime::realtime::allowed_cpus().len() >= 2 {
        expected.extend([("tcp", true), ("unix", true)]);
    }
    assert_eq!(setups, expected);
    for placed in hosts.iter().filter_map(|h| h["placement"].as_str()) {
        assert!(
            placed.starts_with("plant CPU ") && placed.ends_with(" at SCHED_IDLE"),
            "{placed}"
        );
    }
    for h in hosts {
        assert!(number(h, "lockstep_steps_per_s") > 10.0, "{h}");
        assert!(number(h, "floor_round_trips_per_s") > 10.0, "{h}");
        assert_eq!(h["lockstep_rounds"].as_array().unwrap().len(), 2, "{h}");
        assert_eq!(h["floor_rounds"].as_array().unwrap().len(), 2, "{h}");
    }
    assert_eq!(number(&hosts[0], "ratio_to_tcp"), 1.0);
    assert_eq!(
        hosts[0]["lockstep_rounds"], report["lockstep"][0]["rounds"],
        "TCP's rounds are the lockstep part's"
    );
    // Instructions are counted by a full run only (and by the test below).
    assert_eq!(report["instructions"], Value::Null);

    // Scale: one entry per robot count, the aggregate the sum of the robots'.
    let scale = report["scale"].as_array().unwrap();
    assert_eq!(scale.len(), 2);
    for (s, robots) in scale.iter().zip([1usize, 2]) {
        assert_eq!(number(s, "robots") as usize, robots);
        let per: Vec<f64> = s["per_robot_steps_per_s"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(per.len(), robots);
        assert!(per.iter().all(|&r| r > 10.0), "every robot stepped: {s}");
        let sum: f64 = per.iter().sum();
        assert!(
            (number(s, "aggregate_steps_per_s") - sum).abs() < 1e-6 * sum,
            "{s}"
        );
    }
    assert_eq!(number(&scale[0], "speedup"), 1.0);

    // The machine it ran on.
    assert!(number(&report, "machine.cores") >= 1.0);
    assert_eq!(report["machine"]["quick"], Value::Bool(true));
}

#[test]
fn bench_refuses_bad_options_in_one_line() {
    for (args, field) in [
        (&["bench", "--scale", "0"][..], "--scale"),
        (
            &["bench", "--zenoh", "/nonexistent.json5"][..],
            "nonexistent",
        ),
    ] {
        let out = pantograph(args, Duration::from_secs(30));
        assert!(!out.status.success(), "{args:?} was accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(field), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: {stderr}");
    }
}

/// The bench's instruction count on the real binary: callgrind counts the experiment with the
/// shipped truth integration and with its textbook form, and both print the same table.
#[test]
fn callgrind_counts_both_truth_integrations_and_their_tables_agree() {
    if std::process::Command::new("valgrind")
        .arg("--version")
        .output()
        .is_err()
    {
        panto_e2e::skip_or_fail("valgrind not found (apt-get install valgrind)");
        return;
    }
    let counted = panto_bench::instructions(&panto_e2e::binary("pantograph"))
        .unwrap()
        .expect("valgrind is installed");
    assert_eq!(counted.steps, 25_001);
    assert!(counted.same_table, "{counted:?}");
    assert!(counted.per_step > 1000.0, "{counted:?}");
    // An instruction count, not a time: the shipped form does less work per step.
    assert!(counted.ratio_to_textbook < 1.0, "{counted:?}");
}
