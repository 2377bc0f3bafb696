//! Tests of the configuration: loading, validation and its one-line errors.
// Test helpers outside #[test] functions fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use panto_model::params::*;

fn with_line_replaced(from: &str, to: &str) -> String {
    assert!(
        DEFAULT_CONFIG_TOML.contains(from),
        "default config has no {from:?}"
    );
    DEFAULT_CONFIG_TOML.replacen(from, to, 1)
}

#[test]
fn default_config_is_valid_and_paper_values() {
    let c = Config::default_config().unwrap();
    assert_eq!(c.robot.links, Links::PAPER);
    assert_eq!(c.robot.rotor_inertia_kgm2, 4.0e-8);
    assert_eq!(c.robot.torque_constant_nm_per_a, 8.26e-3);
    assert_eq!(c.sensors.counts_per_rev(), 2048);
    assert_eq!(c.control.rate_hz, 10_000.0);
    // The paper's gains file is the shipped one but for the control gains.
    let paper = Config::paper_gains().unwrap();
    assert_eq!(paper.control.dob_gain_rad_s, 628.0);
    assert_eq!(paper.control.velocity_filter_rad_s, 314.0);
    assert_eq!(paper.control.kp_per_s2, 1.0e4);
    assert_eq!((paper.robot, paper.uncertainty), (c.robot, c.uncertainty));
    assert_eq!(
        (paper.sensors, paper.plant, paper.trajectory),
        (c.sensors, c.plant, c.trajectory)
    );
    assert_eq!(
        ControlParams {
            kp_per_s2: c.control.kp_per_s2,
            kv_per_s: c.control.kv_per_s,
            ik_gain_per_step: c.control.ik_gain_per_step,
            dob_gain_rad_s: c.control.dob_gain_rad_s,
            velocity_filter_rad_s: c.control.velocity_filter_rad_s,
            ..paper.control
        },
        c.control
    );
}

#[test]
fn negative_length_names_the_field() {
    let text = with_line_replaced("l2_m = 0.040", "l2_m = -0.040");
    let err = Config::from_toml_str(&text, "t.toml").unwrap_err();
    assert!(err.to_string().contains("robot.links.l2_m"), "{err}");
    assert!(err.to_string().contains("> 0"), "{err}");
}

#[test]
fn nan_names_the_field() {
    let text = with_line_replaced("kp_per_s2 = 6.05e4", "kp_per_s2 = nan");
    let err = Config::from_toml_str(&text, "t.toml").unwrap_err();
    assert!(err.to_string().contains("control.kp_per_s2"), "{err}");
    assert!(err.to_string().contains("finite"), "{err}");
}

#[test]
fn missing_field_names_it() {
    let text = with_line_replaced("payload_kg = 0.003", "");
    let err = Config::from_toml_str(&text, "t.toml").unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("payload_kg") && msg.contains("missing") && msg.contains("[robot]"),
        "{msg}"
    );
    assert!(!msg.contains('\n'), "one line: {msg}");
}

#[test]
fn typo_is_an_unknown_field() {
    let text = with_line_replaced("kv_per_s =", "kv_pers =");
    let err = Config::from_toml_str(&text, "t.toml").unwrap_err();
    assert!(err.to_string().contains("kv_pers"), "{err}");
}

#[test]
fn length_error_that_makes_a_link_negative_is_refused() {
    let text = with_line_replaced(
        "delta_l_m = [",
        "delta_l_m = [0.0, -0.05, 0.0, 0.0, 0.0] # ",
    );
    let err = Config::from_toml_str(&text, "t.toml").unwrap_err();
    assert!(
        err.to_string().contains("robot + uncertainty.links.l1_m"),
        "{err}"
    );
}

#[test]
fn missing_file_is_an_io_error_with_the_path() {
    let err = Config::load(Path::new("/nonexistent/robot.toml")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/robot.toml"), "{err}");
}

#[test]
fn uncertainty_applies_to_lengths_masses_and_friction() {
    let c = Config::default_config().unwrap();
    let a = c.actual_robot();
    let d = c.uncertainty.delta_l_m;
    assert_eq!(a.links.l2_m, c.robot.links.l2_m + d[2]);
    assert_eq!(
        a.link_mass_kg[0],
        c.robot.link_mass_kg[0] * c.uncertainty.mass_scale
    );
    assert!(a.coulomb_friction_nm > c.robot.coulomb_friction_nm);
}
