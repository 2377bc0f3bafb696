//! What the tuner's gains are checked on before they are written: robots they were not tuned
//! on, and the configuration's checks (the stability check included) once more.

use panto_controller::stability;
use panto_model::Config;
use serde::Serialize;

use crate::metrics::ErrorSummary;
use crate::tune::{evaluate, figure, robots, Gains, TuneOptions};

/// How gains do on robots the tuner did not see.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Validation {
    pub robots: usize,
    pub seed: u64,
    /// 95th percentile over the runs of (RMS + max)/2, µm: on the tuning robots, on the new ones.
    pub tuned_p95_um: f64,
    pub unseen_p95_um: f64,
    /// Unseen over tuned.
    pub ratio: f64,
}

/// `gains` on `n` fresh robots (drawn with `seed`, unlike the tuning ones) against the tuning
/// robots of `options`.
pub fn validate(
    config: &Config,
    gains: &Gains,
    options: &TuneOptions,
    n: usize,
    seed: u64,
) -> Result<Validation, String> {
    let p95 = |errors: Vec<ErrorSummary>| {
        crate::tolerance::Spread::of(errors.iter().map(figure).collect()).p95_um
    };
    let tuned = robots(
        config,
        options.robots.max(1),
        options.seed,
        options.tolerance_m,
    );
    let unseen = robots(config, n.max(1), seed, options.tolerance_m);
    let tuned = evaluate(gains, &tuned, &options.circles, options.threads)
        .ok_or("the gains do not run on the tuning robots")?;
    let unseen = evaluate(gains, &unseen, &options.circles, options.threads)
        .ok_or("the gains do not run on a robot they were not tuned on")?;
    let (tuned_p95_um, unseen_p95_um) = (p95(tuned), p95(unseen));
    Ok(Validation {
        robots: n.max(1),
        seed,
        tuned_p95_um,
        unseen_p95_um,
        ratio: unseen_p95_um / tuned_p95_um.max(1e-9),
    })
}

/// The configuration with the chosen gains, checked again before it is written: a candidate
/// the stability check refuses never reaches a file.
pub fn tuned_config(config: &Config, gains: &Gains) -> Result<Config, String> {
    let tuned = gains.config(config);
    tuned.validate().map_err(|e| e.to_string())?;
    stability::check(&tuned.control).map_err(|e| e.to_string())?;
    Ok(tuned)
}
