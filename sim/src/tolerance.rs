//! Monte Carlo over manufacturing tolerances: random link-length errors Δl, uniform within
//! ±tolerance on each of l0..l4, for joint- vs task-space measurement. Samples run on every
//! core; each sample's Δl and noise seed depend only on the base seed and its index, so the
//! report is the same for any number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use panto_controller::Case;
use panto_model::Config;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};
use serde::Serialize;

use crate::closed_loop::LoopError;
use crate::experiment::{run_case, CaseResult, CircleSpec};

#[derive(Debug, Clone)]
pub struct ToleranceOptions {
    pub samples: usize,
    /// Each Δl is drawn uniformly from [−tolerance, +tolerance].
    pub tolerance_m: f64,
    pub seed: u64,
    pub circle: CircleSpec,
    pub cases: Vec<Case>,
    /// Worker threads (0: every core).
    pub threads: usize,
}

/// Median, 95th percentile and maximum of a sample, in µm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub median_um: f64,
    pub p95_um: f64,
    pub max_um: f64,
}

impl Spread {
    /// Nearest-rank percentiles of `values` (sorted here).
    pub fn of(mut values: Vec<f64>) -> Spread {
        if values.is_empty() {
            return Spread {
                median_um: 0.0,
                p95_um: 0.0,
                max_um: 0.0,
            };
        }
        values.sort_by(f64::total_cmp);
        let rank =
            |p: f64| values[((p * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1];
        Spread {
            median_um: rank(0.5),
            p95_um: rank(0.95),
            max_um: values[values.len() - 1],
        }
    }
}

/// Distribution of one case's errors over all samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseSpread {
    pub case: &'static str,
    pub rms: Spread,
    pub max: Spread,
    pub shape_rms: Spread,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ToleranceReport {
    pub samples: usize,
    pub tolerance_um: f64,
    pub circle: String,
    pub seed: u64,
    pub cases: Vec<CaseSpread>,
}

/// The results of every case of one sample, tagged with the sample index.
type SampleOutcome = (usize, Result<Vec<CaseResult>, LoopError>);

/// Δl of sample `index`.
pub fn link_errors(seed: u64, index: usize, tolerance_m: f64) -> [f64; 5] {
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(index as u64),
    );
    match Uniform::new_inclusive(-tolerance_m, tolerance_m) {
        Ok(uniform) => [(); 5].map(|_| uniform.sample(&mut rng)),
        Err(_) => [0.0; 5],
    }
}

/// Runs the Monte Carlo; `progress` is called once per finished sample.
pub fn run(
    config: &Config,
    options: &ToleranceOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<ToleranceReport, LoopError> {
    let threads = match options.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(options.samples.max(1));
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<SampleOutcome>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= options.samples {
                    break;
                }
                let mut sample_config = *config;
                sample_config.uncertainty.delta_l_m =
                    link_errors(options.seed, i, options.tolerance_m);
                let seed = options.seed.wrapping_add(i as u64);
                let outcome: Result<Vec<_>, _> = options
                    .cases
                    .iter()
                    .map(|&c| run_case(&sample_config, c, &options.circle, seed))
                    .collect();
                if let Ok(mut all) = results.lock() {
                    all.push((i, outcome));
                }
                progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            });
        }
    });
    let mut all = results
        .into_inner()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    all.sort_by_key(|(i, _)| *i);
    let mut per_sample = Vec::with_capacity(all.len());
    for (_, outcome) in all {
        per_sample.push(outcome?);
    }
    let cases = options
        .cases
        .iter()
        .enumerate()
        .map(|(ci, &case)| {
            let pick = |f: fn(&CaseResult) -> f64| {
                Spread::of(per_sample.iter().map(|s| f(&s[ci])).collect())
            };
            CaseSpread {
                case: case.name(),
                rms: pick(|r| r.error.rms_um),
                max: pick(|r| r.error.max_um),
                shape_rms: pick(|r| r.error.shape_rms_um),
            }
        })
        .collect();
    Ok(ToleranceReport {
        samples: options.samples,
        tolerance_um: options.tolerance_m * 1e6,
        circle: options.circle.name.clone(),
        seed: options.seed,
        cases,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_nearest_rank() {
        let s = Spread::of((1..=100).map(f64::from).collect());
        assert_eq!((s.median_um, s.p95_um, s.max_um), (50.0, 95.0, 100.0));
        assert_eq!(Spread::of(vec![]).max_um, 0.0);
    }

    #[test]
    fn link_errors_are_seeded_and_bounded() {
        let a = link_errors(1, 3, 0.2e-3);
        assert_eq!(a, link_errors(1, 3, 0.2e-3));
        assert_ne!(a, link_errors(1, 4, 0.2e-3));
        assert!(a.iter().all(|d| d.abs() <= 0.2e-3));
    }
}
