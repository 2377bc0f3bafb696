//! Tests of the tuner on tiny budgets.

// Test helpers outside #[test] functions fail loudly too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use panto_controller::stability;
use panto_model::{Config, ControlParams};
use panto_sim::tune::*;
use panto_sim::validation::tuned_config;

/// The paper's gains as the base: a tiny budget beats them (the shipped gains are already
/// tuned).
fn config() -> Config {
    let mut c = Config::paper_gains().unwrap();
    c.trajectory.turns = 1.2;
    c
}

fn tiny() -> TuneOptions {
    TuneOptions {
        robots: 2,
        circles: vec!["d100um".parse().unwrap()],
        budget: 6,
        seed: 3,
        min_margin: 1.2,
        tolerance_m: 0.2e-3,
        threads: 0,
    }
}

#[test]
fn a_tiny_budget_finds_stable_gains_that_beat_the_configured_ones() {
    let config = config();
    let report = tune(&config, &tiny(), &|_, _| {}).unwrap();
    let chosen = report.chosen.gains.applied(&config.control);
    assert!(stability::check(&chosen).is_ok());
    assert!(report.chosen.margin >= 1.2, "{:?}", report.chosen);
    assert!(report.chosen.score.unwrap() < 1.0, "{:?}", report.chosen);
    assert!(
        report.chosen_errors[0].mean_max_um < report.base_errors[0].mean_max_um,
        "{report:?}"
    );
    assert_eq!(report.tried.len(), 6);
    // Every candidate that ran passed the margin; every refused one says why.
    for t in &report.tried {
        assert!(t.score.is_none() || t.margin >= 1.2, "{t:?}");
        assert!(t.score.is_some() || t.refused.is_some(), "{t:?}");
    }
}

/// Configured gains below the margin at this rate (the shipped 10 kHz gains at 1 kHz) are no
/// fallback: a candidate that passes is chosen even if it scores worse, or `tune` says none
/// did.
#[test]
fn configured_gains_below_the_margin_are_never_kept() {
    let mut config = Config::default_config().unwrap();
    config.trajectory.turns = 1.2;
    config.control.rate_hz = 1000.0;
    let base = margin(&config.control, 4.0);
    assert!(base > 1.0 && base < 1.2, "{base}");
    let report = tune(
        &config,
        &TuneOptions {
            budget: 40,
            ..tiny()
        },
        &|_, _| {},
    )
    .unwrap();
    assert!(report.chosen.margin >= 1.2, "{:?}", report.chosen);
    assert_ne!(report.chosen.gains, report.base.gains);
    let none = TuneOptions {
        budget: 2,
        min_margin: 4.0,
        ..tiny()
    };
    let err = tune(&config, &none, &|_, _| {}).unwrap_err();
    assert!(
        err.contains("stability margin of 1.0") && err.contains("below the required 4.00"),
        "{err}"
    );
}

#[test]
fn an_unstable_or_unmarginal_candidate_is_never_written_out() {
    let config = config();
    let reckless = Gains {
        dob_gain_rad_s: 3000.0,
        velocity_filter_rad_s: 314.0,
        wn_rad_s: 100.0,
        ik_gain_per_step: 0.3,
    };
    assert_eq!(margin(&reckless.applied(&config.control), 4.0), 0.0);
    let err = tuned_config(&config, &reckless).unwrap_err();
    assert!(err.contains("unstable"), "{err}");
    let paper = Gains::of(&config.control);
    let written = tuned_config(&config, &paper).unwrap();
    assert_eq!(written.control, config.control);
}

#[test]
fn the_margin_widens_until_the_loop_fails_and_robots_depend_only_on_the_seed() {
    let config = config();
    let m = margin(&config.control, 4.0);
    assert!(m > 1.0 && m <= 4.0, "{m}");
    let [low, high] = config.control.stability_inertia_ratio;
    let at = |f: f64| ControlParams {
        stability_inertia_ratio: [low / f, high * f],
        ..config.control
    };
    assert!(stability::check(&at(m)).is_ok());
    if m < 4.0 {
        assert!(stability::check(&at(m * 1.01)).is_err());
    }
    let a = robots(&config, 3, 9, 0.2e-3);
    let b = robots(&config, 3, 9, 0.2e-3);
    assert_eq!(
        a.iter().map(|r| r.config).collect::<Vec<_>>(),
        b.iter().map(|r| r.config).collect::<Vec<_>>()
    );
    assert_ne!(a[0].config.uncertainty, a[1].config.uncertainty);
}
