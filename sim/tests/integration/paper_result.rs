//! The paper's result, asserted with margins on the in-process closed loop (docs/control.md §8).
//!
//! Every run uses the shipped robot with the paper's gains (deploy/paper-gains.toml): nominal
//! links of Table I, the truth off by Δl = [+0.1, +0.2, −0.3, +0.2, −0.1] mm, link masses
//! +30 %, 2 g of unmodelled payload and 0.1 mNm of unmodelled Coulomb friction; 10 kHz,
//! estimate delay 1. The last test pins what the shipped (tuned) gains do on the same robot.

// Test helpers outside #[test] functions fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use panto_controller::Case;
use panto_model::{Config, Uncertainty};
use panto_sim::experiment::{run_case, run_case_with, CaseResult, CircleSpec};

fn config() -> Config {
    let mut c = Config::paper_gains().expect("the paper's gains");
    // Two turns keep the suite quick; scoring starts after the first period either way.
    c.trajectory.turns = 2.0;
    c
}

fn d100um() -> CircleSpec {
    "d100um".parse().expect("circle")
}

fn run(config: &Config, case: Case) -> CaseResult {
    run_case(config, case, &d100um(), 1).expect("run")
}

/// Only the kinematic uncertainty: the dynamic model is exact.
fn kinematic_only(mut c: Config) -> Config {
    c.uncertainty = Uncertainty {
        delta_l_m: c.uncertainty.delta_l_m,
        ..Uncertainty::NONE
    };
    c
}

#[test]
fn task_dob_tracks_near_the_psd_floor() {
    let r = run(&config(), Case::TaskDob);
    assert!(
        r.error.max_um <= 2.0,
        "task-dob max {:.3} µm",
        r.error.max_um
    );
    assert!(
        r.error.rms_um < 1.0,
        "task-dob rms {:.3} µm",
        r.error.rms_um
    );
    assert_eq!(r.faults, 0);
    assert_eq!(r.saturated_steps, 0);
}

#[test]
fn task_measurement_tracks_within_a_few_um_despite_link_errors() {
    // Case 3 and 4 with the link-length errors and an exact dynamic model: the kinematic error
    // cancels (eq. 18) and both track the 100 µm circle within a few µm.
    let c = kinematic_only(config());
    for case in [Case::TaskPd, Case::TaskDob] {
        let r = run(&c, case);
        assert!(
            r.error.max_um < 3.0,
            "{}: max {:.3} µm",
            case.name(),
            r.error.max_um
        );
    }
}

#[test]
fn joint_measurement_errs_by_tens_of_um_and_higher_gains_do_not_help() {
    let base = config();
    let mut stiff = base;
    // ωn 100 → 150 rad/s, still critically damped and stable at 10 kHz.
    stiff.control.kp_per_s2 = 2.25e4;
    stiff.control.kv_per_s = 300.0;
    for case in [Case::JointPd, Case::JointDob] {
        let r = run(&base, case);
        let s = run(&stiff, case);
        assert!(
            r.error.rms_um > 50.0,
            "{}: rms {:.1} µm",
            case.name(),
            r.error.rms_um
        );
        assert!(
            r.error.max_um > 100.0,
            "{}: max {:.1} µm",
            case.name(),
            r.error.max_um
        );
        assert!(
            s.error.rms_um > 0.8 * r.error.rms_um,
            "{}: rms {:.1} µm at ωn 150 vs {:.1} µm at ωn 100",
            case.name(),
            s.error.rms_um,
            r.error.rms_um
        );
    }
    // Two orders of magnitude between joint and task measurement (docs/control.md §8).
    let joint = run(&base, Case::JointDob).error.rms_um;
    let task = run(&base, Case::TaskDob).error.rms_um;
    assert!(
        joint / task > 100.0,
        "joint/task rms ratio {:.0}",
        joint / task
    );
}

#[test]
fn dob_clearly_lowers_the_error_under_mass_and_friction_error() {
    let c = config();
    let pd = run(&c, Case::TaskPd);
    let dob = run(&c, Case::TaskDob);
    assert!(
        dob.error.rms_um < 0.1 * pd.error.rms_um,
        "task: dob {:.3} vs pd {:.3}",
        dob.error.rms_um,
        pd.error.rms_um
    );
    // In joint space the link-length offset dominates; without it the dynamic part shows.
    let mut no_dl = c;
    no_dl.uncertainty.delta_l_m = [0.0; 5];
    let pd = run(&no_dl, Case::JointPd);
    let dob = run(&no_dl, Case::JointDob);
    assert!(
        dob.error.rms_um < 0.75 * pd.error.rms_um,
        "joint: dob {:.1} vs pd {:.1}",
        dob.error.rms_um,
        pd.error.rms_um
    );
}

#[test]
fn link_errors_move_the_joint_error_and_leave_the_task_error() {
    let c = config();
    let mut other = c;
    other.uncertainty.delta_l_m = [-0.2e-3, 0.1e-3, 0.3e-3, -0.3e-3, 0.2e-3];
    let joint = (
        run(&c, Case::JointPd).error,
        run(&other, Case::JointPd).error,
    );
    let offset_change = ((joint.0.offset_um[0] - joint.1.offset_um[0]).powi(2)
        + (joint.0.offset_um[1] - joint.1.offset_um[1]).powi(2))
    .sqrt();
    assert!(
        offset_change > 50.0,
        "joint offset moved only {offset_change:.1} µm"
    );
    for case in [Case::TaskPd, Case::TaskDob] {
        let (a, b) = (run(&c, case).error, run(&other, case).error);
        assert!(
            (a.rms_um - b.rms_um).abs() < 0.05 * a.rms_um.max(1.0),
            "{}: {:.3} vs {:.3}",
            case.name(),
            a.rms_um,
            b.rms_um
        );
        assert!(
            (a.max_um - b.max_um).abs() < 0.2,
            "{}: max {:.3} vs {:.3}",
            case.name(),
            a.max_um,
            b.max_um
        );
    }
}

/// Every published sample of a run, as bits.
fn trace(config: &Config, case: Case, seed: u64) -> Vec<u64> {
    let mut bits = Vec::new();
    run_case_with(config, case, &d100um(), seed, |s| {
        bits.extend(s.truth.position_m.map(f64::to_bits));
        bits.extend(s.command.current_a.map(f64::to_bits));
        bits.extend(s.estimate.task_disturbance_n.map(f64::to_bits));
        bits.extend(s.sensors.psd_counts.map(|c| c as u64));
    })
    .expect("run");
    bits
}

#[test]
fn same_configuration_and_seed_give_bit_identical_trajectories() {
    let mut c = config();
    c.trajectory.turns = 1.0;
    for case in Case::ALL {
        assert_eq!(trace(&c, case, 7), trace(&c, case, 7), "{}", case.name());
    }
    // The seed drives the PSD noise, so task measurement sees it.
    assert_ne!(trace(&c, Case::TaskDob, 7), trace(&c, Case::TaskDob, 8));
}

/// The shipped gains (tuned by `pantograph tune` for this robot at 10 kHz) on the shipped
/// robot: task-dob within 0.2 µm RMS and 0.6 µm max on the 100 µm circle, 1.5 µm max on a
/// 10 mm circle, 1 µm max on the 100 µm circle with twice the unmodelled friction.
#[test]
fn the_shipped_tuned_gains_track_the_100um_circle_within_0p2um_rms() {
    let mut shipped = Config::default_config().expect("shipped config");
    shipped.trajectory.turns = 2.0;
    let r = run(&shipped, Case::TaskDob);
    assert!(
        r.error.rms_um <= 0.2 && r.error.max_um <= 0.6,
        "{:?}",
        r.error
    );
    let wide = run_case(
        &shipped,
        Case::TaskDob,
        &"d10mm".parse().expect("circle"),
        1,
    )
    .expect("run");
    assert!(wide.error.max_um <= 1.5, "{:?}", wide.error);
    let mut friction = shipped;
    friction.uncertainty.extra_coulomb_friction_nm *= 2.0;
    let r = run(&friction, Case::TaskDob);
    assert!(r.error.max_um <= 1.0, "{:?}", r.error);
    // And they beat the paper's on the same robot and noise.
    let paper = run(&config(), Case::TaskDob);
    assert!(run(&shipped, Case::TaskDob).error.max_um < paper.error.max_um);
}
