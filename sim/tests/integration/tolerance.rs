//! The Monte Carlo is reproducible whatever the thread count.

// Test helpers outside #[test] functions fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use panto_controller::Case;
use panto_model::Config;
use panto_sim::tolerance::{run, ToleranceOptions};

#[test]
fn report_is_independent_of_threads() {
    let mut c = Config::default_config().expect("config");
    c.trajectory.turns = 1.1;
    let options = |threads| ToleranceOptions {
        samples: 3,
        tolerance_m: 0.3e-3,
        seed: 5,
        circle: "d100um".parse().expect("circle"),
        cases: vec![Case::JointPd, Case::TaskDob],
        threads,
    };
    let one = run(&c, &options(1), &|_| {}).expect("run");
    let two = run(&c, &options(2), &|_| {}).expect("run");
    assert_eq!(one, two);
    assert!(one.cases[0].rms.median_um > 10.0 * one.cases[1].rms.max_um);
}
