//! The soak run (ignored: not in CI's time). Realtime at 1 kHz for ten minutes
//! (`PANTOGRAPH_SOAK_S` seconds) with a recording, the observer killed and restarted every
//! minute, and 1 % of the estimates and of the observer's sensor samples dropped on receive.
//! It asserts that the recording lacks nothing but what its counters say, that the robot
//! never leaves the workspace, and that memory stays flat; and prints the figures.
//!
//! `cargo nextest run --cargo-profile ci -E 'test(soak)' --run-ignored only --no-capture`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use panto_e2e::stack::{circle, realtime_dob_config, start_with, words, Flags};
use panto_e2e::{binary, Reaped};
use panto_protocol::{keys, Node, Stepping, Truth};
use panto_recording::recording::Recording;

/// Resident memory of a process, in kB (0 when it is gone).
fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(0)
}

#[test]
#[ignore = "a ten-minute soak: run it on purpose (see the module's doc)"]
fn soak_realtime_1khz_with_recording_observer_restarts_and_loss() {
    let _guard = panto_e2e::alone();
    let seconds: u64 = std::env::var("PANTOGRAPH_SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let restart_every = Duration::from_secs(60.min(seconds / 3).max(5));
    let mut config = realtime_dob_config();
    // One circle for the whole run (2 s a turn) and a bit.
    config.trajectory.turns = (seconds as f64 / 2.0).ceil() + 5.0;
    let observer_loss = "--inject-faults drop=0.01,seed=3,keys=sensors";
    let stack = start_with(
        "soak",
        &config,
        Stepping::Realtime,
        &Flags {
            controller: words("--case task-dob --inject-faults drop=0.01,seed=7,keys=estimate"),
            observer: words(observer_loss),
            ..Flags::default()
        },
    );
    let dir = stack.config_path.parent().unwrap().to_path_buf();
    let file = dir.join("soak.mcap");
    let mut recorder = Command::new(binary("pantograph"))
        .args(["record", "--json", "--connect", &stack.hub, "--duration"])
        .arg(format!("{}s", seconds + 5))
        .arg(&file)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let recorder_pid = recorder.id();
    let stderr = recorder.stderr.take().unwrap();
    let mut lines = std::io::BufReader::new(stderr).lines();
    loop {
        let line = lines.next().expect("the recorder's ready line").unwrap();
        if line.starts_with("recording ") {
            break;
        }
    }
    std::thread::spawn(move || lines.for_each(drop));
    let mut truth = stack
        .client
        .bus
        .subscriber::<Truth>(&keys::truth("r0"), 1 << 16)
        .unwrap();
    circle(&stack, &config.trajectory.turns.to_string());

    let center = config.trajectory.center_m;
    let mut farthest_m: f64 = 0.0;
    let mut observer: Option<Reaped> = None;
    let mut restarts = 0;
    let mut memory: Vec<(f64, [u64; 4])> = Vec::new();
    let started = Instant::now();
    let mut next_restart = started + restart_every;
    let mut next_sample = started;
    let observer_pid =
        |o: &Option<Reaped>| o.as_ref().map_or(stack.pid(Node::Observer), Reaped::id);
    while started.elapsed() < Duration::from_secs(seconds) {
        if let Some(t) = truth.recv_timeout(Duration::from_millis(50)) {
            let d = (t.position_m[0] - center[0]).hypot(t.position_m[1] - center[1]);
            farthest_m = farthest_m.max(if d.is_finite() { d } else { f64::INFINITY });
        }
        while let Some(t) = truth.try_recv() {
            let d = (t.position_m[0] - center[0]).hypot(t.position_m[1] - center[1]);
            farthest_m = farthest_m.max(if d.is_finite() { d } else { f64::INFINITY });
        }
        let now = Instant::now();
        if now >= next_sample {
            memory.push((
                started.elapsed().as_secs_f64(),
                [
                    rss_kb(stack.pid(Node::Plant)),
                    rss_kb(stack.pid(Node::Controller)),
                    rss_kb(observer_pid(&observer)),
                    rss_kb(recorder_pid),
                ],
            ));
            next_sample = now + Duration::from_secs(10);
        }
        if now >= next_restart {
            // SIGKILL the observer (the first is the stack's own), start another with the
            // same injected loss.
            match observer.take() {
                Some(o) => drop(o),
                None => stack.sigkill(Node::Observer),
            }
            observer = Some(Reaped::new(
                stack
                    .spawn("observer", &observer_loss.split(' ').collect::<Vec<_>>())
                    .spawn()
                    .unwrap(),
            ));
            restarts += 1;
            next_restart = now + restart_every;
        }
    }
    let plant = stack.stats(Node::Plant);
    let controller = stack.controller();
    let out = panto_e2e::wait_output(recorder, Duration::from_secs(60));
    assert!(out.status.success(), "the recorder failed");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    // Nothing lost in the recording but what its counters say: per stream, the step indices
    // missing from the file are the gaps it reported.
    let recording = Recording::open(&file).unwrap();
    let runs = recording.runs();
    assert_eq!(runs.len(), 1, "one plant run");
    let run = &runs[0];
    let missing = |steps: Vec<u64>| {
        let (first, last) = (steps[0], steps[steps.len() - 1]);
        (last - first + 1) - steps.len() as u64
    };
    let counted = |key: &str| summary["streams"][key]["gaps"].as_u64().unwrap();
    let truth_missing = missing(run.truth.keys().copied().collect());
    let sensors_missing = missing(run.sensors.keys().copied().collect());
    let commands_missing = missing(run.commands.keys().copied().collect());
    eprintln!(
        "soak: {seconds} s realtime 1 kHz; plant {} steps, {} overruns, {} watchdog trips, \
         latency p50/p99/max {:.0}/{:.0}/{:.0} µs; controller: estimates fresh {} stale {} \
         missing {}; {restarts} observer restarts; farthest from the centre {:.1} µm; \
         recording: {} truth, {} sensors, {} commands; missing truth {truth_missing} \
         sensors {sensors_missing} commands {commands_missing}; recorder summary {summary}",
        plant.steps,
        plant.overruns,
        plant.plant().unwrap().watchdog_trips,
        plant.latency_p50_us,
        plant.latency_p99_us,
        plant.latency_max_us,
        controller.estimates_fresh,
        controller.estimates_stale,
        controller.estimates_missing,
        farthest_m * 1e6,
        run.truth.len(),
        run.sensors.len(),
        run.commands.len(),
    );
    for (t, kb) in &memory {
        eprintln!(
            "soak memory at {t:>5.0} s: plant {} kB, controller {} kB, observer {} kB, recorder {} kB",
            kb[0], kb[1], kb[2], kb[3]
        );
    }
    assert_eq!(truth_missing, counted("panto/r0/plant/truth"));
    assert_eq!(sensors_missing, counted("panto/r0/plant/sensors"));
    assert_eq!(commands_missing, counted("panto/r0/controller/command"));
    // The robot never left the workspace: within 1 mm of the 50 µm circle's centre.
    assert!(farthest_m < 1e-3, "{} µm from the centre", farthest_m * 1e6);
    assert!(restarts >= 2, "{restarts} restarts");
    // Memory flat: after the first minute, no process grew by more than 10 % + 4 MB.
    let settled = memory
        .iter()
        .find(|(t, _)| *t >= 60.0_f64.min(seconds as f64 / 3.0))
        .map(|(_, kb)| *kb)
        .unwrap();
    let last = memory.last().unwrap().1;
    for (i, name) in ["plant", "controller", "recorder"].iter().enumerate() {
        let i = if i == 2 { 3 } else { i };
        assert!(
            last[i] <= settled[i] + settled[i] / 10 + 4096,
            "{name}: {} kB after the first minute, {} kB at the end",
            settled[i],
            last[i]
        );
    }
}
