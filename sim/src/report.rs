//! Human-readable tables of experiment and Monte Carlo results (JSON comes from serde).

use std::fmt::Write;

use panto_controller::Case;
use panto_model::Config;

use crate::experiment::CaseResult;
use crate::tolerance::ToleranceReport;

/// One line describing the uncertainty the results were obtained under.
pub fn describe_conditions(config: &Config, seed: u64) -> String {
    let u = &config.uncertainty;
    let dl: Vec<String> = u
        .delta_l_m
        .iter()
        .map(|d| format!("{:+.2}", d * 1e3))
        .collect();
    format!(
        "{:.0} Hz, seed {seed}, estimate delay {} step(s); truth: Δl(l0..l4) = [{}] mm, link mass ×{:.2}, \
         payload +{:.1} g, friction τc +{:.2} mNm",
        config.control.rate_hz,
        config.control.estimate_delay_steps,
        dl.join(", "),
        u.mass_scale,
        u.extra_payload_kg * 1e3,
        u.extra_coulomb_friction_nm * 1e3,
    )
}

/// The experiment table: one row per case and circle.
pub fn experiment_table(results: &[CaseResult]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<8} {:<10} {:>9} {:>9} {:>11} {:>11} {:>20}",
        "circle", "case", "rms µm", "max µm", "shape rms", "shape max", "offset x,y µm"
    );
    for r in results {
        let e = &r.error;
        let _ = writeln!(
            out,
            "{:<8} {:<10} {:>9.3} {:>9.3} {:>11.3} {:>11.3} {:>20}",
            r.circle,
            r.case,
            e.rms_um,
            e.max_um,
            e.shape_rms_um,
            e.shape_max_um,
            format!("{:+.2}, {:+.2}", e.offset_um[0], e.offset_um[1]),
        );
    }
    out
}

/// What each case name in the tables means.
pub fn case_legend(cases: &[Case]) -> String {
    cases
        .iter()
        .map(|c| format!("  {:<10} {}\n", c.name(), c.description()))
        .collect()
}

/// The Monte Carlo table: error distribution per case.
pub fn tolerance_table(report: &ToleranceReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} samples, Δl uniform in ±{:.0} µm on l0..l4, circle {}, seed {}",
        report.samples, report.tolerance_um, report.circle, report.seed
    );
    let _ = writeln!(
        out,
        "{:<10} {:>26} {:>26} {:>26}",
        "case", "rms µm (p50/p95/max)", "max µm (p50/p95/max)", "shape rms (p50/p95/max)"
    );
    for c in &report.cases {
        let f = |s: &crate::tolerance::Spread| {
            format!("{:.2} / {:.2} / {:.2}", s.median_um, s.p95_um, s.max_um)
        };
        let _ = writeln!(
            out,
            "{:<10} {:>26} {:>26} {:>26}",
            c.case,
            f(&c.rms),
            f(&c.max),
            f(&c.shape_rms)
        );
    }
    out
}
