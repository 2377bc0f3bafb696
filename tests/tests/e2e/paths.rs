//! The planner's time-optimal duration against an independent implementation: the `toppra`
//! package (PyPI, 0.6) solves the same constraint rows of the same paths.

use std::process::Command;

use panto_model::{Config, Vector2};
use panto_path::geometry::contours;
use panto_path::topp::durations;
use panto_path::{shapes, Robot, Step};

/// panto-path's TOPP-RA duration for a square with blended corners and a figure-eight is within
/// 5 % of toppra's on the same rows (measured: 0.002 %).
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
