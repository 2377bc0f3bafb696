//! Bad input against the real processes on loopback: fuzzed bytes on every subscribed key and
//! every queryable while a lockstep circle runs, requests that must be refused naming their
//! field, and configuration files every binary must refuse with one clear line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use panto_controller::Case;
use panto_e2e::stack::{start, Stack};
use panto_e2e::{binary, config_file, process_exists, wait_output};
use panto_model::Config;
use panto_protocol::{
    decode, decode_json, encode, keys, Ack, CircleParams, Command, ConfigReply, ConfigRequest,
    Estimate, Header, Measurement, Message, PathRequest, ResetRequest, Sensors, TrajectoryCommand,
    TrajectoryRequest, Truth,
};
use panto_protocol::{Node, Stepping};
use panto_sim::experiment::{run_case_with, CircleSpec};
use panto_supervisor::distributed::run_case;

/// A seeded byte generator (splitmix64).
struct Bytes(u64);

impl Bytes {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> usize {
        (self.next() % n) as usize
    }

    fn vec(&mut self, len: usize) -> Vec<u8> {
        (0..len).map(|_| self.next() as u8).collect()
    }
}

fn valid_sensors() -> Sensors {
    Sensors {
        header: Header::new(3, 4),
        encoder_counts: [1, 2],
        psd_counts: [3, 4],
        applied_current_a: [0.1, 0.2],
        flags: 0,
    }
}

/// Junk of every kind the issue names: random, truncated, wrong version, valid postcard of
/// another type, huge length prefixes. Only what `M` refuses to decode is returned (so none of
/// it can take effect, and each is a counted error).
fn junk<M: Message>(rng: &mut Bytes, json: bool) -> Vec<u8> {
    loop {
        let bytes = match rng.below(6) {
            0 => {
                let len = 1 + rng.below(120);
                rng.vec(len)
            }
            1 => {
                let mut b = encode(&valid_sensors());
                b.truncate(rng.below(b.len() as u64));
                b
            }
            2 => {
                let mut s = valid_sensors();
                s.header.version = 2 + rng.below(1000) as u16;
                encode(&s)
            }
            3 => encode(&Truth {
                header: Header::new(1, 2),
                q_rad: [1.0, 2.0],
                qd_rad_s: [0.0; 2],
                position_m: [0.01, 0.06],
                torque_nm: [0.0; 2],
            }),
            // A NodeStats whose `node` string claims 2^63 bytes.
            4 => {
                let mut b = encode(&valid_sensors());
                b.truncate(1 + rng.below(20));
                b.extend_from_slice(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
                b.extend(rng.vec(16));
                b
            }
            _ => {
                let mut b = encode(&valid_sensors());
                let at = rng.below(b.len() as u64);
                b[at] ^= 1 << rng.below(8);
                b
            }
        };
        let decodes = if json {
            decode_json::<M>(&bytes).is_ok()
        } else {
            decode::<M>(&bytes).is_ok()
        };
        if !bytes.is_empty() && !decodes {
            return bytes;
        }
    }
}

#[derive(Default)]
struct Sent {
    sensors: u64,
    commands: u64,
    estimates: u64,
    /// Malformed requests to the controller's queryables that decode their payload.
    controller_requests: u64,
    plant_requests: u64,
    observer_requests: u64,
}

/// Sends junk on every key and every queryable until `stop`; checks each reply on the way.
/// Sets `started` once the nodes have answered it and a first round is sent.
fn fuzz(stack: &Stack, stop: &AtomicBool, started: &AtomicBool) -> Sent {
    let bus = panto_bus::Bus::open(&panto_bus::BusOptions {
        connect: vec![stack.hub.clone()],
        ..Default::default()
    })
    .unwrap();
    let mut rng = Bytes(42);
    let mut sent = Sent::default();
    let timeout = Duration::from_secs(5);
    let refused = |replies: Vec<Result<Vec<u8>, panto_bus::ReplyError>>, json: bool, what: &str| {
        assert_eq!(replies.len(), 1, "{what}: one reply");
        let reply = replies.into_iter().next().unwrap().unwrap();
        // An Ack, or a ConfigReply (which starts like one), in the request's format.
        let (accepted, reason) = if json {
            let a: Ack = decode_json(&reply).unwrap();
            (a.accepted, a.reason)
        } else {
            match decode::<Ack>(&reply) {
                Ok(a) => (a.accepted, a.reason),
                Err(_) => {
                    let c: ConfigReply = decode(&reply).unwrap();
                    (c.accepted, c.reason)
                }
            }
        };
        assert!(
            !accepted && reason.starts_with("request:"),
            "{what}: {reason}"
        );
    };
    // A fresh session learns the queryables as its links come up: wait until every node
    // answers (with queries that carry no payload, so that nothing is counted).
    let ready = Instant::now() + Duration::from_secs(20);
    let probes = [
        keys::status("r0"),
        keys::stats("r0", Node::Plant),
        keys::stats("r0", Node::Controller),
        keys::stats("r0", Node::Observer),
    ];
    while probes
        .iter()
        .any(|k| bus.get_raw(k, None, timeout).unwrap().is_empty())
    {
        assert!(
            Instant::now() < ready,
            "the fuzzer's session sees the nodes"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let deadline = Instant::now() + Duration::from_secs(300);
    while !stop.load(Ordering::Relaxed) && Instant::now() < deadline {
        bus.put_raw(&keys::sensors("r0"), junk::<Sensors>(&mut rng, false))
            .unwrap();
        sent.sensors += 1;
        bus.put_raw(&keys::command("r0"), junk::<Command>(&mut rng, false))
            .unwrap();
        sent.commands += 1;
        bus.put_raw(&keys::estimate("r0"), junk::<Estimate>(&mut rng, false))
            .unwrap();
        sent.estimates += 1;
        let json = rng.below(2) == 0;
        let format = if json { "?format=json" } else { "" };
        let ask = |key: String, payload: Vec<u8>| {
            bus.get_raw(&format!("{key}{format}"), Some(payload), timeout)
                .unwrap()
        };
        refused(
            ask(
                keys::trajectory("r0"),
                junk::<TrajectoryRequest>(&mut rng, json),
            ),
            json,
            "trajectory",
        );
        refused(
            ask(keys::config("r0"), junk::<ConfigRequest>(&mut rng, json)),
            json,
            "config",
        );
        refused(
            ask(keys::path("r0"), junk::<PathRequest>(&mut rng, json)),
            json,
            "path",
        );
        sent.controller_requests += 3;
        for node in Node::ALL {
            refused(
                ask(
                    keys::reset("r0", node),
                    junk::<ResetRequest>(&mut rng, json),
                ),
                json,
                node.name(),
            );
        }
        sent.controller_requests += 1;
        sent.plant_requests += 1;
        sent.observer_requests += 1;
        // Queryables that take no payload answer as usual whatever comes with the query.
        for key in [
            keys::status("r0"),
            keys::stats("r0", Node::Plant),
            keys::stats("r0", Node::Controller),
            keys::stats("r0", Node::Observer),
        ] {
            let replies = ask(key.clone(), rng.vec(32));
            assert!(
                replies.len() == 1 && replies[0].is_ok(),
                "{key}: {replies:?}"
            );
        }
        // The observer's newest estimate (none for a moment after a reset: an error reply).
        let replies = ask(keys::estimate("r0"), rng.vec(32));
        assert!(
            replies.len() == 1
                && replies[0].as_ref().map_or_else(
                    |e| e.refusal().is_some_and(|t| t.contains("no estimate yet")),
                    |_| true
                ),
            "estimate: {replies:?}"
        );
        started.store(true, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(20));
    }
    sent
}

#[test]
fn fuzzed_bytes_on_every_key_and_queryable_are_counted_and_leave_the_loop_bit_identical() {
    let _guard = panto_e2e::side_by_side();
    let mut config = Config::default_config().unwrap();
    // One turn (30 000 steps) of fuzzing: enough for hundreds of rounds of junk on every key;
    // bit identity and the counts do not need the shipped three.
    config.trajectory.turns = 1.0;
    let stack = start("fuzz", &config, Stepping::Lockstep, "task-dob");
    let pids: Vec<u32> = stack.nodes.pids().into_iter().map(|(_, p)| p).collect();
    let stop = Arc::new(AtomicBool::new(false));
    let started = AtomicBool::new(false);
    let spec: CircleSpec = "d100um".parse().unwrap();
    let (sent, remote, result) = std::thread::scope(|scope| {
        let fuzzer = scope.spawn(|| fuzz(&stack, &stop, &started));
        // Fuzzing from the start of the run to its end.
        panto_e2e::wait_for("the fuzzer under way", Duration::from_secs(30), || {
            started.load(Ordering::Relaxed) || fuzzer.is_finished()
        });
        let mut remote = Vec::new();
        let result = run_case(
            &stack.client,
            &config,
            Case::TaskDob,
            &spec,
            5,
            Some(&mut remote),
            &mut |_, _| {},
        );
        stop.store(true, Ordering::Relaxed);
        (fuzzer.join().unwrap(), remote, result.unwrap())
    });
    assert!(sent.sensors > 100, "{} junk samples per key", sent.sensors);
    eprintln!(
        "fuzzed: {} junk samples on each of 3 keys, {} malformed requests to the controller, {} \
         to the plant, {} to the observer",
        sent.sensors, sent.controller_requests, sent.plant_requests, sent.observer_requests
    );

    // The loop is unaffected: the very trajectory of the in-process run, bit for bit.
    let mut local = Vec::new();
    let in_process = run_case_with(&config, Case::TaskDob, &spec, 5, |s| {
        local.push(s.truth.position_m)
    })
    .unwrap();
    let bits =
        |p: &[[f64; 2]]| -> Vec<u64> { p.iter().flat_map(|xy| xy.map(f64::to_bits)).collect() };
    assert!(
        bits(&remote) == bits(&local),
        "the fuzzed run differs from the in-process one"
    );
    assert_eq!(
        result.error.max_um.to_bits(),
        in_process.error.max_um.to_bits()
    );

    // Every node alive, every malformed sample and request counted (delivery is reliable;
    // the nodes may still be draining their queues: bounded wait).
    for pid in pids {
        assert!(process_exists(pid), "node {pid} exited");
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let (p, c, o) = (
            stack.stats(Node::Plant),
            stack.stats(Node::Controller),
            stack.stats(Node::Observer),
        );
        let bad = |s: &panto_protocol::NodeStats| s.bad_requests;
        let seen = [
            (p.decode_errors, sent.commands),
            (c.decode_errors, sent.sensors + sent.estimates),
            (o.decode_errors, sent.sensors),
            (bad(&p), sent.plant_requests),
            (bad(&c), sent.controller_requests),
            (bad(&o), sent.observer_requests),
        ];
        if seen.iter().all(|(got, want)| got == want) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "counted (got, sent): plant decode, controller decode, observer decode, plant \
             requests, controller requests, observer requests: {seen:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn circle(
    center_m: [f64; 2],
    radius_m: f64,
    period_s: f64,
    turns: f64,
    ramp_s: f64,
) -> TrajectoryCommand {
    TrajectoryCommand::Circle(CircleParams {
        center_m,
        radius_m,
        period_s,
        turns,
        ramp_s,
    })
}

#[test]
fn bad_requests_are_refused_naming_the_field_and_nothing_moves() {
    let _guard = panto_e2e::side_by_side();
    let config = Config::default_config().unwrap();
    let stack = start("refusals", &config, Stepping::Lockstep, "task-dob");
    let c = [0.015, 0.065];
    let nan = f64::NAN;
    let inf = f64::INFINITY;
    let trajectories = [
        (circle([nan, 0.065], 5e-5, 2.0, 1.0, 0.5), "center_m"),
        (circle([0.015, inf], 5e-5, 2.0, 1.0, 0.5), "center_m"),
        (circle(c, nan, 2.0, 1.0, 0.5), "radius_m"),
        (circle(c, inf, 2.0, 1.0, 0.5), "radius_m"),
        (circle(c, -5e-5, 2.0, 1.0, 0.5), "radius_m"),
        (circle(c, 5e-5, -2.0, 1.0, 0.5), "period_s"),
        (circle(c, 5e-5, nan, 1.0, 0.5), "period_s"),
        (circle(c, 5e-5, 0.0, 1.0, 0.5), "period_s"),
        (circle(c, 5e-5, 2.0, nan, 0.5), "turns"),
        (circle(c, 5e-5, 2.0, -1.0, 0.5), "turns"),
        (circle(c, 5e-5, 2.0, 1.0, -0.5), "ramp_s"),
        // Leaves the workspace.
        (circle([0.015, 0.2], 5e-5, 2.0, 1.0, 0.5), "center_m"),
        (circle(c, 0.05, 2.0, 1.0, 0.5), "radius_m"),
        // Passes near the stretched-leg singularity at the top of the workspace.
        (circle([0.015, 0.0775], 1e-3, 2.0, 1.0, 0.5), "radius_m"),
        // A 10 mm circle in 20 ms: hundreds of amperes.
        (circle(c, 0.01, 0.02, 1.0, 0.01), "period_s"),
        (
            TrajectoryCommand::Hold {
                position_m: [nan, 0.06],
            },
            "position_m",
        ),
        (
            TrajectoryCommand::Hold {
                position_m: [0.5, 0.5],
            },
            "position_m",
        ),
    ];
    let steps = stack.stats(Node::Plant).steps;
    let before = panto_e2e::stack::newest(&mut stack.truth());
    for (command, field) in trajectories {
        let ack = stack.client.trajectory(command).unwrap();
        assert!(!ack.accepted, "{command:?} accepted");
        assert!(
            ack.reason.starts_with(&format!("{field}:")),
            "{command:?}: {} should name {field}",
            ack.reason
        );
    }
    let gains = [
        (Some(nan), None, "kp_per_s2"),
        (Some(-1.0), None, "kp_per_s2"),
        (None, Some(inf), "kv_per_s"),
        (None, Some(-3.0), "kv_per_s"),
        // Finite, positive, and unstable with the DOB at 10 kHz.
        (Some(1e9), None, "kp_per_s2, kv_per_s"),
    ];
    let kp = stack
        .client
        .config(config_request(None, None))
        .unwrap()
        .kp_per_s2;
    for (kp_per_s2, kv_per_s, field) in gains {
        let reply = stack
            .client
            .config(config_request(kp_per_s2, kv_per_s))
            .unwrap();
        assert!(!reply.accepted, "{kp_per_s2:?} {kv_per_s:?} accepted");
        assert!(
            reply.reason.starts_with(&format!("{field}:")),
            "{} should name {field}",
            reply.reason
        );
    }
    assert_eq!(
        stack
            .client
            .config(config_request(None, None))
            .unwrap()
            .kp_per_s2,
        kp,
        "refused gains changed nothing"
    );
    let ack = stack
        .client
        .reset(
            Node::Plant,
            &ResetRequest {
                header: Header::new(0, 0),
                seed: 1,
                position_m: Some([0.5, 0.5]),
                measurement: None,
                dob: None,
            },
        )
        .unwrap();
    assert!(
        !ack.accepted && ack.reason.starts_with("position_m:"),
        "{}",
        ack.reason
    );

    crate::paths::path_refusals(&stack);

    // Nothing moved: the plant took no step and the end effector is where it was.
    panto_e2e::observation_window(Duration::from_millis(500));
    assert_eq!(
        stack.stats(Node::Plant).steps,
        steps,
        "a refused request moved the plant"
    );
    let after = panto_e2e::stack::newest(&mut stack.truth());
    assert_eq!(after.position_m, before.position_m);
    assert_eq!(
        stack.client.controller_status().unwrap().motion,
        panto_protocol::MotionState::Stopped
    );

    // The CLI says the same in one line and exits non-zero.
    for (args, field) in [
        (vec!["circle", "--diameter", "100mm"], "radius_m"),
        (
            vec![
                "circle",
                "--diameter",
                "20mm",
                "--period",
                "20ms",
                "--ramp",
                "10ms",
            ],
            "period_s",
        ),
        (
            vec!["circle", "--diameter", "100um", "--center", "15mm,200mm"],
            "center_m",
        ),
        // Timed on the way: it passes a singularity, refused before anything is sent.
        (vec!["move", "--to", "15mm,200mm"], "singularity"),
    ] {
        let out = wait_output(
            stack
                .cli(&args)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap(),
            Duration::from_secs(30),
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} accepted");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.contains(field), "{args:?}: {stderr}");
    }
    assert_eq!(stack.stats(Node::Plant).steps, steps);
}

fn config_request(kp_per_s2: Option<f64>, kv_per_s: Option<f64>) -> ConfigRequest {
    ConfigRequest {
        header: Header::new(0, 0),
        measurement: Some(Measurement::Task),
        dob: None,
        kp_per_s2,
        kv_per_s,
    }
}

#[test]
fn every_binary_refuses_a_bad_configuration_in_one_line_with_a_non_zero_exit() {
    let (_, path) = config_file("bad-config", 1.0);
    let text = panto_model::params::DEFAULT_CONFIG_TOML;
    let dir = path.parent().unwrap().to_path_buf();
    let cases = [
        (
            "typo",
            text.replacen("kv_per_s =", "kv_pers =", 1),
            "control.kv_pers",
        ),
        (
            "unit",
            text.replacen("rate_hz = 10000.0", "rate_hz = \"10kHz\"", 1),
            "control.rate_hz",
        ),
        (
            "range",
            text.replacen("l2_m = 0.040", "l2_m = -0.040", 1),
            "robot.links.l2_m",
        ),
    ];
    for (tag, contents, _) in &cases {
        assert_ne!(contents, text, "{tag}: the edit applies");
        std::fs::write(dir.join(format!("{tag}.toml")), contents).unwrap();
    }
    let missing = dir.join("no-such-file.toml");
    for program in ["plant-sim", "controller", "observer", "pantograph"] {
        let run = |file: &std::path::Path| {
            let mut cmd = std::process::Command::new(binary(program));
            if program == "pantograph" {
                cmd.arg("experiment");
            }
            let child = cmd
                .arg("--config")
                .arg(file)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            wait_output(child, Duration::from_secs(30))
        };
        let mut expectations: Vec<(std::path::PathBuf, String)> = cases
            .iter()
            .map(|(tag, _, field)| (dir.join(format!("{tag}.toml")), field.to_string()))
            .collect();
        expectations.push((missing.clone(), missing.display().to_string()));
        for (file, field) in expectations {
            let out = run(&file);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(
                out.status.code(),
                Some(1),
                "{program} {}: {stderr}",
                file.display()
            );
            assert_eq!(stderr.trim_end().lines().count(), 1, "{program}: {stderr}");
            assert!(
                stderr.contains(&field),
                "{program}: {stderr:?} should name {field}"
            );
        }
    }
}
