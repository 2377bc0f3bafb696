//! Paths end to end: the planner's time-optimal duration against an independent
//! implementation (the `toppra` package, PyPI 0.6, solves the same constraint rows of the same
//! paths), and the refusals of a path upload on a running controller (called from
//! `bad_input`'s stack, where nothing may move).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::Duration;

use panto_e2e::stack::Stack;
use panto_protocol::{keys, Ack, Header, PathPart, PathPoint, PathRequest, TrajectoryCommand};

use panto_model::{Config, Vector2};
use panto_path::geometry::contours;
use panto_path::topp::durations;
use panto_path::{shapes, Robot, Step};

/// panto-path's TOPP-RA duration for a square with blended corners and a figure-eight is within
/// 5 % of toppra's on the same rows (measured: 0.006 % at most).
#[test]
fn the_time_optimal_duration_agrees_with_toppra() {
    if !panto_e2e::python_has(
        "toppra",
        "PANTOGRAPH_REQUIRE_PYTHON_TOPPRA",
        "pip install toppra==0.6.10",
    ) {
        return;
    }
    let config = Config::default_config().unwrap();
    let robot = Robot::from_config(&config);
    let c = Vector2::new(0.015, 0.065);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/python/toppra_check.py"
    );
    let dir = std::env::temp_dir().join(format!("panto-toppra-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, program) in [
        ("square", shapes::square(c, 0.01, 0.2e-3)),
        ("figure-eight", shapes::figure_eight(c, 0.01, 0.006)),
    ] {
        let Step::Feed { moves, tolerance_m } = &program.steps[0] else {
            panic!("{name}: one feed step")
        };
        let contour = &contours(moves, *tolerance_m)[0];
        let problem = panto_path::timing::problem(&robot, contour).unwrap();
        let x = problem.solve().unwrap();
        let ours: f64 = durations(&problem.s, &x).iter().sum();
        let points: Vec<[f64; 2]> = problem.s.iter().map(|&s| contour.at(s).p.into()).collect();
        let file = dir.join(format!("{name}.json"));
        let json = serde_json::json!({
            "s": problem.s, "per_point": problem.per_point, "rows": problem.rows,
            "x_max": problem.x_max, "points": points,
        });
        std::fs::write(&file, json.to_string()).unwrap();
        let out = Command::new("python3")
            .arg(script)
            .arg(&file)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let reply: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let theirs = reply["duration_s"].as_f64().unwrap();
        eprintln!("{name}: panto-path {ours:.6} s, toppra {theirs:.6} s");
        assert!(
            (ours / theirs - 1.0).abs() <= 0.05,
            "{name}: {ours} s against {theirs} s"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// One part of a path upload, sent as any client would; the controller's Ack.
fn path_part(stack: &Stack, upload: u64, part: PathPart) -> Ack {
    let request = PathRequest {
        header: Header::new(0, 0),
        upload,
        part,
    };
    let timeout = Duration::from_secs(30);
    match stack
        .client
        .bus
        .get::<PathRequest, Ack>(&keys::path("r0"), Some(&request), timeout)
        .unwrap()
    {
        panto_bus::Answer::Replies(replies) => replies.into_iter().next().unwrap().unwrap(),
        panto_bus::Answer::Unmatched => panic!("no controller serves {}", keys::path("r0")),
    }
}

/// A path upload taken in parts, and every way it is refused: out of order, malformed,
/// oversized, a sample out of the workspace, a start away from the robot, an unknown number.
pub fn path_refusals(stack: &Stack) {
    let refused = |ack: Ack, field: &str| {
        assert!(
            !ack.accepted && ack.reason.starts_with(&format!("{field}:")),
            "{} should name {field}",
            ack.reason
        );
    };
    let status = stack.client.controller_status().unwrap();
    let at = status
        .position_m
        .expect("a stopped controller says where the robot is");
    let config = Config::default_config().unwrap();
    let timed = |from: [f64; 2], to: [f64; 2]| {
        panto_path::time(
            &panto_path::Robot::from_config(&config),
            &panto_path::shapes::point_to_point(to.into()),
            from.into(),
        )
        .unwrap()
    };
    let begin = |n: usize| PathPart::Begin {
        period_s: 1e-3,
        points: n as u32,
    };
    let points = |offset: usize, p: &[PathPoint]| PathPart::Points {
        offset: offset as u32,
        points: p.to_vec(),
    };
    refused(
        path_part(stack, 1, points(0, &[PathPoint::default()])),
        "upload",
    );
    refused(
        path_part(
            stack,
            1,
            PathPart::Begin {
                period_s: f64::NAN,
                points: 3,
            },
        ),
        "part.period_s",
    );
    // Over the request size limit (6000 samples are about 320 KB): refused before decoding.
    let many = vec![PathPoint::default(); 6000];
    assert!(path_part(stack, 1, begin(6000)).accepted);
    refused(path_part(stack, 1, points(0, &many)), "request");

    // A path of its own, valid, sent in parts of 100 samples, that starts 1 mm away: checked
    // and accepted, then refused at the start naming the distance.
    let away = [at[0] + 1e-3, at[1]];
    let path = timed(away, [at[0] + 6e-3, at[1]]);
    let upload = |number: u64, path: &panto_path::TimedPath| -> Ack {
        let ack = path_part(stack, number, begin(path.points.len()));
        assert!(ack.accepted, "{}", ack.reason);
        for (i, part) in path.points.chunks(100).enumerate() {
            let ack = path_part(stack, number, points(100 * i, part));
            assert!(ack.accepted, "{}", ack.reason);
        }
        path_part(stack, number, PathPart::End)
    };
    assert!(path.points.len() > 300);
    let ack = upload(2, &path);
    assert!(ack.accepted, "{}", ack.reason);
    let start = stack
        .client
        .trajectory(TrajectoryCommand::Path { upload: 2 })
        .unwrap();
    refused(start.clone(), "upload");
    assert!(
        start.reason.contains("1000.0 µm from the robot"),
        "{}",
        start.reason
    );

    // One sample out of the workspace: the whole path is refused, naming the sample.
    let mut bad = timed(at, [at[0] + 1e-3, at[1]]);
    let k = bad.points.len() / 2;
    bad.points[k].position_m = [0.015, 0.2];
    let ack = upload(3, &bad);
    refused(ack.clone(), "points");
    assert!(ack.reason.contains("workspace"), "{}", ack.reason);
    refused(
        stack
            .client
            .trajectory(TrajectoryCommand::Path { upload: 3 })
            .unwrap(),
        "upload",
    );
    refused(
        stack
            .client
            .trajectory(TrajectoryCommand::Path { upload: 12345 })
            .unwrap(),
        "upload",
    );
}
