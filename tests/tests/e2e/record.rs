//! `pantograph record`, `replay` and `plot` on the real processes: a recording read back with
//! the `mcap` crate and with the Python `mcap` package, replayed bit for bit, stopped by
//! SIGINT, and drawn.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use panto_e2e::stack::{circle_wait, max_error, realtime_dob_config, start, Stack};
use panto_e2e::{pantograph, wait_output};
use panto_model::Config;
use panto_protocol::{decode_json, Command as Cmd, Estimate, Header, ResetRequest, Sensors, Truth};
use panto_protocol::{Node, Stepping};

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("panto-record-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `pantograph record` as a child, once it says it is recording (it prints that line only
/// when every node routes its samples to it); its stderr goes to `<file>.log`.
fn recorder(stack: &Stack, file: &Path) -> Child {
    let log = file.with_extension("log");
    let child = stack
        .cli(&["record", file.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    panto_e2e::wait_for("the recorder's ready line", Duration::from_secs(30), || {
        std::fs::read_to_string(&log).is_ok_and(|t| t.contains("recording panto/r0/**"))
    });
    child
}

/// SIGINT, as Ctrl-C; the recorder's output.
fn interrupt(child: Child) -> String {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let out = wait_output(child, Duration::from_secs(30));
    assert!(
        out.status.success(),
        "recorder: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Per JSON channel: the step indices of the run `epoch` (or of every run), in file order.
struct ReadBack {
    seqs: BTreeMap<String, Vec<(u32, u64)>>,
    counts: BTreeMap<String, u64>,
    schemas: BTreeSet<String>,
}

fn read_back(file: &Path) -> ReadBack {
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("the file has its summary section");
    let stats = summary.stats.expect("statistics in the summary");
    let mut seqs: BTreeMap<String, Vec<(u32, u64)>> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut schemas = BTreeSet::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        if m.channel.message_encoding == "protobuf" {
            // The linkage's scene, drawn by the live view's code.
            assert_eq!(m.channel.topic, "panto/r0/view/linkage");
            let schema = m.channel.schema.as_ref().expect("the scene's schema");
            assert_eq!(
                (schema.name.as_str(), schema.encoding.as_str()),
                ("foxglove.SceneUpdate", "protobuf")
            );
            schemas.insert(schema.name.clone());
            continue;
        }
        if m.channel.message_encoding != "json" {
            assert_eq!(m.channel.message_encoding, "postcard");
            assert!(m.channel.topic.starts_with("postcard/panto/r0/"));
            continue;
        }
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("JSON channels have a schema");
        assert_eq!(schema.encoding, "jsonschema");
        schemas.insert(schema.name.clone());
        // Each message decodes as its type, and its MCAP sequence is its step index.
        let topic = m.channel.topic.as_str();
        let header: Header = match topic.rsplit('/').next().unwrap() {
            "sensors" => decode_json::<Sensors>(&m.data).unwrap().header,
            "truth" => decode_json::<Truth>(&m.data).unwrap().header,
            "command" => decode_json::<Cmd>(&m.data).unwrap().header,
            "estimate" => decode_json::<Estimate>(&m.data).unwrap().header,
            "event" => {
                decode_json::<panto_protocol::ControllerEvent>(&m.data)
                    .unwrap()
                    .header
            }
            // Derived by the recorder: the error and the reference at a truth sample.
            "error" | "reference" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                serde_json::from_value(v["header"].clone()).unwrap()
            }
            other => panic!("unexpected channel {other}"),
        };
        assert_eq!(m.sequence, header.seq as u32);
        seqs.entry(topic.to_string())
            .or_default()
            .push((header.epoch, header.seq));
    }
    assert_eq!(stats.message_count, counts.values().sum::<u64>());
    ReadBack {
        seqs,
        counts,
        schemas,
    }
}

/// The Python `mcap` package reads the file: message counts per topic, and every JSON message
/// validated against its channel's schema (with `jsonschema`).
fn python_counts(file: &Path) -> Option<BTreeMap<String, u64>> {
    if !panto_e2e::python_has(
        "mcap, jsonschema",
        "PANTOGRAPH_REQUIRE_PYTHON_MCAP",
        "pip install mcap==1.6.0 jsonschema==4.26.0",
    ) {
        return None;
    }
    const SCRIPT: &str = r#"
import json, sys
import jsonschema
from mcap.reader import make_reader
counts, validators = {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.message_encoding == "json":
            if schema.id not in validators:
                s = json.loads(schema.data)
                validators[schema.id] = jsonschema.validators.validator_for(s)(s)
            validators[schema.id].validate(json.loads(message.data))
    assert sum(counts.values()) == summary.statistics.message_count
print(json.dumps(counts))
"#;
    let out = Command::new("python3")
        .args(["-c", SCRIPT, file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python mcap: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// Every step index once per channel in `epoch`, contiguous from the first to the last.
fn assert_every_step_once(back: &ReadBack, epoch: u32, streams: &[&str]) -> u64 {
    let mut steps = 0;
    for stream in streams {
        let topic = format!("panto/r0/{stream}");
        let seqs: Vec<u64> = back.seqs[&topic]
            .iter()
            .filter(|(e, _)| *e == epoch)
            .map(|(_, s)| *s)
            .collect();
        assert!(seqs.len() > 1000, "{topic}: {} steps", seqs.len());
        let unique: BTreeSet<u64> = seqs.iter().copied().collect();
        assert_eq!(unique.len(), seqs.len(), "{topic}: a step index twice");
        let (first, last) = (seqs[0], *seqs.last().unwrap());
        assert_eq!(
            last - first + 1,
            seqs.len() as u64,
            "{topic}: gaps between steps {first} and {last}"
        );
        steps = steps.max(seqs.len() as u64);
    }
    steps
}

fn replay_ok(file: &Path) -> String {
    let out = pantograph(
        &["replay", file.to_str().unwrap()],
        Duration::from_secs(120),
    );
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "replay: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("identical bit for bit"), "{text}");
    // Only what was on the way when the recording stopped is left out: a few periods.
    for line in text.lines() {
        if let Some((n, _)) = line
            .split_once(" (")
            .and_then(|(_, rest)| rest.split_once(" at the end left out"))
        {
            let n: u64 = n.parse().unwrap();
            assert!(n <= 500, "{n} commands left out at the end: {line}");
        }
    }
    text
}

#[test]
fn a_lockstep_circle_recorded_until_sigint_reads_back_whole_and_replays_bit_for_bit() {
    // Alone: "0 sequence gaps" needs a recorder that gets the CPU to keep up.
    let _guard = panto_e2e::alone();
    let mut config = Config::default_config().unwrap();
    config.trajectory.turns = 0.5;
    let dir = scratch("ls");
    let file = dir.join("run.mcap");
    let stack = start("record-ls", &config, Stepping::Lockstep, "task-dob");
    let rec = recorder(&stack, &file);
    let max_um = max_error(circle_wait(&stack, "0.5"));
    assert!(max_um < 2.0, "{max_um} µm");
    // Then a path from where the circle ended: its samples go into the recording, which
    // replays it too.
    let moved = wait_output(
        stack
            .cli(&["move", "--to", "15.5mm,65mm", "--wait", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
        Duration::from_secs(60),
    );
    assert!(
        moved.status.success(),
        "{}",
        String::from_utf8_lossy(&moved.stderr)
    );
    let printed = interrupt(rec);
    assert!(printed.contains(" 0 sequence gaps, 0 dropped"), "{printed}");

    let back = read_back(&file);
    let epoch = back.seqs["panto/r0/plant/sensors"].last().unwrap().0;
    // 10 kHz, half a turn of a 2 s circle after a 0.5 s ramp: thousands of steps.
    let steps = assert_every_step_once(
        &back,
        epoch,
        &[
            "plant/sensors",
            "plant/truth",
            "controller/command",
            "observer/estimate",
        ],
    );
    assert!(steps > 10_000, "{steps} steps");
    for t in [
        "panto.Sensors",
        "panto.Truth",
        "panto.Command",
        "panto.Estimate",
        "panto.ControllerEvent",
        "panto.view.TrackingError",
        "panto.view.ReferencePoint",
        "foxglove.SceneUpdate",
    ] {
        assert!(back.schemas.contains(t), "{t} in {:?}", back.schemas);
    }
    // The linkage's scene at 50 Hz of sample time: one per 200 truth samples at 10 kHz.
    let scenes = back.counts["panto/r0/view/linkage"];
    let expected = back.counts["panto/r0/plant/truth"] / 200;
    assert!(
        scenes.abs_diff(expected) <= 2,
        "{scenes} scenes for {expected} fiftieths of a second"
    );
    // The path's samples, announced as it started.
    let events = std::fs::read(&file).unwrap();
    let path_parts = mcap::MessageStream::new(&events)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|m| m.channel.topic == "panto/r0/controller/event")
        .filter(|m| String::from_utf8_lossy(&m.data).contains("\"path_samples\""))
        .count();
    assert_eq!(path_parts, 1, "one part of samples for a short move");
    // The live view's derived channels, so that its layout opens the recording: one error
    // and one reference per truth sample from the circle's start on.
    let errors = back.counts["panto/r0/view/error"];
    assert_eq!(errors, back.counts["panto/r0/view/reference"]);
    assert!(
        errors > 10_000 && errors <= back.counts["panto/r0/plant/truth"],
        "{errors} errors"
    );
    // The JSON and postcard channels of a key hold the same messages.
    for (topic, n) in &back.counts {
        if let Some(key) = topic.strip_prefix("postcard/") {
            assert_eq!(back.counts[key], *n, "{topic}");
        }
    }
    if let Some(py) = python_counts(&file) {
        assert_eq!(py, back.counts, "Python mcap vs the mcap crate");
    }
    replay_ok(&file);

    // The figure of the recording: its size is the one asked for.
    let png = dir.join("run.png");
    let out = pantograph(
        &[
            "plot",
            file.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
            "--size",
            "640x480",
        ],
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(png_size(&png), (640, 480));
    let svg = dir.join("run.svg");
    let out = pantograph(
        &["plot", file.to_str().unwrap(), "-o", svg.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(out.status.success());
    assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));
    let out = pantograph(
        &["plot", file.to_str().unwrap(), "-o", "fig.jpg"],
        Duration::from_secs(60),
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("must end in .png or .svg"));
    assert!(!out.status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_realtime_run_records_every_plant_step_and_replays_with_the_estimates_it_used() {
    let _guard = panto_e2e::alone();
    let mut config = realtime_dob_config();
    config.trajectory.turns = 1.0;
    let dir = scratch("rt");
    let file = dir.join("run.mcap");
    let stack = start("record-rt", &config, Stepping::Realtime, "task-dob");
    let rec = recorder(&stack, &file);
    // A fresh run while recording: the controller's start is in the file.
    let epoch = 4242;
    let reset = ResetRequest {
        header: Header::new(0, 0).in_epoch(epoch),
        seed: 5,
        position_m: None,
        measurement: None,
        dob: None,
    };
    for node in [Node::Controller, Node::Observer, Node::Plant] {
        assert!(stack.client.reset(node, &reset).unwrap().accepted, "{node}");
    }
    let max_um = max_error(circle_wait(&stack, "1"));
    assert!(max_um < 20.0, "{max_um} µm");
    let printed = interrupt(rec);
    assert!(printed.contains(" 0 dropped"), "{printed}");

    let back = read_back(&file);
    // The plant publishes every step; the controller and the observer answer the newest
    // sample, so their streams may skip steps under load.
    let steps = assert_every_step_once(&back, epoch, &["plant/sensors", "plant/truth"]);
    assert!(steps > 2000, "{steps} steps at 1 kHz");
    if let Some(py) = python_counts(&file) {
        assert_eq!(py, back.counts);
    }
    replay_ok(&file);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.len() > 1000, "a non-empty figure");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn plot_and_replay_refuse_empty_and_foreign_files_in_one_line() {
    let dir = scratch("bad");
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let text = dir.join("notes.mcap");
    std::fs::write(&text, b"not a recording\n").unwrap();
    // A valid MCAP file with no pantograph stream in it.
    let foreign = dir.join("foreign.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&foreign).unwrap(),
        ))
        .unwrap();
        let ch = w
            .add_channel(0, "/camera/info", "json", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, b"{}").unwrap();
        w.finish().unwrap();
    }
    let png = dir.join("x.png");
    for (file, says) in [
        (&empty, "empty file"),
        (&text, "not a readable MCAP recording"),
        (&foreign, "no pantograph streams"),
    ] {
        for args in [
            vec!["plot", file.to_str().unwrap(), "-o", png.to_str().unwrap()],
            vec!["replay", file.to_str().unwrap()],
        ] {
            let out = pantograph(&args, Duration::from_secs(30));
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success(), "{args:?}");
            assert!(err.contains(says), "{args:?}: {err}");
            assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        }
    }
    assert!(!png.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
