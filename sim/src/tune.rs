//! `pantograph tune`: control gains for the configured robot, rate and estimate delay.
//!
//! A candidate is the DOB cut-off g, the velocity filter's cut-off, the PD's natural frequency
//! ωn (critically damped: Kp = ωn², Kv = 2ωn) and the IK integrator's gain. Every candidate
//! must first pass the exact discrete stability check with a margin: stable over the
//! configured inertia-ratio range `control.stability_inertia_ratio` widened by the factor
//! `min_margin` on both sides. A refused candidate is never run, scored or written out.
//!
//! The score is the task-dob tracking error on the configured circles over a Monte Carlo of
//! robots drawn from the configured uncertainty (link lengths, masses, payload, friction, PSD
//! noise seed), relative to the base gains on the same robots: the mean over robots and
//! circles of e / e_base with e = (RMS + max)/2. Below 1 beats the base gains.
//!
//! The best candidates are then stressed (PSD noise σ = 1 µm, 3× the unmodelled friction, the
//! mass ratio at either end of its range, one step more estimate delay). One that does worse
//! than the paper's gains or the configured ones under a stress (by more than 10 %), or that
//! the stability check refuses there while they pass, is fragile and not chosen.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use panto_controller::{stability, Case};
use panto_model::{Config, ControlParams};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::experiment::{run_case, CircleSpec};
use crate::metrics::ErrorSummary;
use crate::tolerance::link_errors;

/// The gains the tuner searches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gains {
    pub dob_gain_rad_s: f64,
    pub velocity_filter_rad_s: f64,
    /// Critically damped PD: Kp = ωn², Kv = 2ωn.
    pub wn_rad_s: f64,
    pub ik_gain_per_step: f64,
}

impl Gains {
    /// The gains of a configuration (ωn from Kp).
    pub fn of(control: &ControlParams) -> Gains {
        Gains {
            dob_gain_rad_s: control.dob_gain_rad_s,
            velocity_filter_rad_s: control.velocity_filter_rad_s,
            wn_rad_s: control.kp_per_s2.sqrt(),
            ik_gain_per_step: control.ik_gain_per_step,
        }
    }

    /// `control` with these gains.
    pub fn applied(&self, control: &ControlParams) -> ControlParams {
        ControlParams {
            dob_gain_rad_s: self.dob_gain_rad_s,
            velocity_filter_rad_s: self.velocity_filter_rad_s,
            kp_per_s2: self.wn_rad_s * self.wn_rad_s,
            kv_per_s: 2.0 * self.wn_rad_s,
            ik_gain_per_step: self.ik_gain_per_step,
            ..*control
        }
    }

    /// `config` with these gains.
    pub fn config(&self, config: &Config) -> Config {
        Config {
            control: self.applied(&config.control),
            ..*config
        }
    }
}

/// The largest factor m ≤ `limit` such that the loop is stable for every Mn/M in
/// [low/m, high·m] of `control.stability_inertia_ratio`; 0 when it fails at m = 1.
pub fn margin(control: &ControlParams, limit: f64) -> f64 {
    let stable_at = |m: f64| {
        let [low, high] = control.stability_inertia_ratio;
        let widened = ControlParams {
            stability_inertia_ratio: [low / m, high * m],
            ..*control
        };
        stability::check(&widened).is_ok()
    };
    if !stable_at(1.0) {
        return 0.0;
    }
    if stable_at(limit) {
        return limit;
    }
    let (mut lo, mut hi) = (1.0, limit);
    for _ in 0..12 {
        let mid = (lo * hi).sqrt();
        if stable_at(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// What to search and how hard.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    /// Random robots of the Monte Carlo.
    pub robots: usize,
    pub circles: Vec<CircleSpec>,
    /// Candidates tried (refused ones included), besides the base gains.
    pub budget: usize,
    pub seed: u64,
    /// Required stability margin (see [`margin`]), e.g. 1.2.
    pub min_margin: f64,
    /// Each Δl of a random robot is uniform in ±this.
    pub tolerance_m: f64,
    /// Worker threads (0: every core).
    pub threads: usize,
}

/// One candidate and how it fared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trial {
    pub gains: Gains,
    pub margin: f64,
    /// Mean of e / e_base over robots and circles (None: refused or not run).
    pub score: Option<f64>,
    /// Why it was not run, or not chosen.
    pub refused: Option<String>,
}

/// Errors of one gain set on one condition, over the robots, per circle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CircleErrors {
    pub circle: String,
    pub mean_rms_um: f64,
    pub mean_max_um: f64,
    pub worst_max_um: f64,
}

/// One stress condition: the chosen, the configured and the paper's gains under it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stress {
    pub condition: String,
    /// Mean (RMS + max)/2 over the stressed robots and circles, µm (None: refused there).
    pub chosen_um: Option<f64>,
    pub base_um: Option<f64>,
    pub paper_um: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TuneReport {
    pub rate_hz: f64,
    pub estimate_delay_steps: u32,
    pub robots: usize,
    pub base: Trial,
    /// The paper's gains (deploy/paper-gains.toml) on the same robots, scored alike.
    pub paper: Trial,
    pub chosen: Trial,
    pub chosen_errors: Vec<CircleErrors>,
    pub base_errors: Vec<CircleErrors>,
    pub paper_errors: Vec<CircleErrors>,
    pub robustness: Vec<Stress>,
    pub tried: Vec<Trial>,
}

/// A robot of the Monte Carlo: the truth it is simulated with and its noise seed.
#[derive(Debug, Clone, Copy)]
pub struct Robot {
    pub config: Config,
    pub seed: u64,
}

/// `n` robots drawn from the configured uncertainty: Δl uniform in ±`tolerance_m`, link mass
/// scale over the configured inertia-ratio range, payload up to twice the configured extra,
/// unmodelled Coulomb friction between half and twice the configured. Robot i depends only on
/// `seed` and i.
pub fn robots(config: &Config, n: usize, seed: u64, tolerance_m: f64) -> Vec<Robot> {
    let [low, high] = config.control.stability_inertia_ratio;
    (0..n)
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7475_6e65 ^ ((i as u64) << 20));
            let mut c = *config;
            c.uncertainty.delta_l_m = link_errors(seed, i, tolerance_m);
            c.uncertainty.mass_scale = rng.random_range((1.0 / high)..=(1.0 / low));
            c.uncertainty.extra_payload_kg =
                rng.random_range(0.0..=2.0 * config.uncertainty.extra_payload_kg);
            let tau = config.uncertainty.extra_coulomb_friction_nm;
            c.uncertainty.extra_coulomb_friction_nm = rng.random_range(0.5 * tau..=2.0 * tau);
            Robot {
                config: c,
                seed: seed.wrapping_add(1000 + i as u64),
            }
        })
        .collect()
}

/// Task-dob errors of `gains` on every robot and circle (robot-major), on `threads` threads.
/// None when a run cannot be set up (the controller refuses the gains).
pub fn evaluate(
    gains: &Gains,
    robots: &[Robot],
    circles: &[CircleSpec],
    threads: usize,
) -> Option<Vec<ErrorSummary>> {
    let jobs: Vec<(usize, usize)> = (0..robots.len())
        .flat_map(|r| (0..circles.len()).map(move |c| (r, c)))
        .collect();
    let threads = match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .clamp(1, jobs.len().max(1));
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Option<ErrorSummary>)>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(r, c)) = jobs.get(j) else { break };
                let robot = &robots[r];
                let config = gains.config(&robot.config);
                let outcome = run_case(&config, Case::TaskDob, &circles[c], robot.seed)
                    .ok()
                    .filter(|res| res.error.max_um.is_finite())
                    .map(|res| res.error);
                if let Ok(mut all) = results.lock() {
                    all.push((j, outcome));
                }
            });
        }
    });
    let mut all = results
        .into_inner()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    all.sort_by_key(|(j, _)| *j);
    all.into_iter().map(|(_, e)| e).collect()
}

/// (RMS + max)/2 of one run, µm: the figure the score compares.
pub(crate) fn figure(e: &ErrorSummary) -> f64 {
    0.5 * (e.rms_um + e.max_um)
}

/// Mean of e / e_base over matching runs.
fn relative(errors: &[ErrorSummary], base: &[ErrorSummary]) -> f64 {
    let sum: f64 = errors
        .iter()
        .zip(base)
        .map(|(e, b)| figure(e) / figure(b).max(1e-9))
        .sum();
    sum / errors.len().max(1) as f64
}

/// Per-circle means over the robots.
fn per_circle(errors: &[ErrorSummary], circles: &[CircleSpec]) -> Vec<CircleErrors> {
    circles
        .iter()
        .enumerate()
        .map(|(c, spec)| {
            let of: Vec<&ErrorSummary> = errors.iter().skip(c).step_by(circles.len()).collect();
            let n = of.len().max(1) as f64;
            CircleErrors {
                circle: spec.name.clone(),
                mean_rms_um: of.iter().map(|e| e.rms_um).sum::<f64>() / n,
                mean_max_um: of.iter().map(|e| e.max_um).sum::<f64>() / n,
                worst_max_um: of.iter().map(|e| e.max_um).fold(0.0, f64::max),
            }
        })
        .collect()
}

/// Log-uniform in [low, high].
fn log_uniform(rng: &mut ChaCha8Rng, low: f64, high: f64) -> f64 {
    (low.ln() + rng.random::<f64>() * (high.ln() - low.ln())).exp()
}

/// Candidate `i` of the search: the first half drawn over wide ranges, the rest around the
/// best so far.
pub fn candidate(
    rng: &mut ChaCha8Rng,
    i: usize,
    budget: usize,
    best: &Gains,
    rate_hz: f64,
) -> Gains {
    // No cut-off above a fifth of the sampling rate (Nyquist with room for the Tustin maps).
    let top = 0.2 * std::f64::consts::TAU * rate_hz;
    if i < budget.div_ceil(2) {
        Gains {
            dob_gain_rad_s: log_uniform(rng, 50.0, (8000.0f64).min(top)),
            velocity_filter_rad_s: log_uniform(rng, 50.0, (4000.0f64).min(top)),
            wn_rad_s: log_uniform(rng, 20.0, 300.0),
            ik_gain_per_step: rng.random_range(0.1..=0.5),
        }
    } else {
        let mut jitter =
            |x: f64, spread: f64| x * (spread * (2.0 * rng.random::<f64>() - 1.0)).exp();
        Gains {
            dob_gain_rad_s: jitter(best.dob_gain_rad_s, 0.4).min(top),
            velocity_filter_rad_s: jitter(best.velocity_filter_rad_s, 0.4).min(top),
            wn_rad_s: jitter(best.wn_rad_s, 0.3).clamp(5.0, 500.0),
            ik_gain_per_step: jitter(best.ik_gain_per_step, 0.2).clamp(0.05, 0.6),
        }
    }
}

/// A stress condition: its name and the change it makes to a robot's configuration.
type Condition = (String, Box<dyn Fn(&mut Config) + Sync>);

/// The stress conditions.
fn stresses(config: &Config) -> Vec<Condition> {
    let [low, high] = config.control.stability_inertia_ratio;
    let delay = config.control.estimate_delay_steps + 1;
    vec![
        (
            "PSD noise σ 1 µm".into(),
            Box::new(|c: &mut Config| c.sensors.psd_noise_m = 1e-6),
        ),
        (
            "3× unmodelled friction".into(),
            Box::new(|c: &mut Config| c.uncertainty.extra_coulomb_friction_nm *= 3.0),
        ),
        (
            format!("links at Mn/M = {high}"),
            Box::new(move |c: &mut Config| c.uncertainty.mass_scale = 1.0 / high),
        ),
        (
            format!("links at Mn/M = {low}"),
            Box::new(move |c: &mut Config| c.uncertainty.mass_scale = 1.0 / low),
        ),
        (
            format!("estimate delay {delay} steps"),
            Box::new(move |c: &mut Config| c.control.estimate_delay_steps = delay),
        ),
    ]
}

/// Mean figure of `gains` on `robots` changed by `condition` (None: refused there).
fn stressed(
    gains: &Gains,
    condition: &(dyn Fn(&mut Config) + Sync),
    robots: &[Robot],
    circles: &[CircleSpec],
    threads: usize,
) -> Option<f64> {
    let under: Vec<Robot> = robots
        .iter()
        .map(|r| {
            let mut config = r.config;
            condition(&mut config);
            Robot {
                config,
                seed: r.seed,
            }
        })
        .collect();
    let control = under.first().map(|r| gains.applied(&r.config.control))?;
    stability::check(&control).ok()?;
    let errors = evaluate(gains, &under, circles, threads)?;
    Some(errors.iter().map(figure).sum::<f64>() / errors.len().max(1) as f64)
}

/// One candidate: refused below the stability margin, else run on every robot and scored
/// against the base gains' errors.
fn trial(
    gains: Gains,
    m: f64,
    options: &TuneOptions,
    robots: &[Robot],
    base_errors: &[ErrorSummary],
) -> (Trial, Option<Vec<ErrorSummary>>) {
    if m < options.min_margin {
        let why = match m {
            0.0 => "unstable over the configured inertia ratios".to_string(),
            m => format!("stability margin {m:.2} below {:.2}", options.min_margin),
        };
        (
            Trial {
                gains,
                margin: m,
                score: None,
                refused: Some(why),
            },
            None,
        )
    } else {
        match evaluate(&gains, robots, &options.circles, options.threads) {
            Some(errors) => {
                let score = relative(&errors, base_errors);
                (
                    Trial {
                        gains,
                        margin: m,
                        score: Some(score),
                        refused: None,
                    },
                    Some(errors),
                )
            }
            None => (
                Trial {
                    gains,
                    margin: m,
                    score: None,
                    refused: Some("a run could not be set up".into()),
                },
                None,
            ),
        }
    }
}

/// Why gains are fragile: refused, or more than 10 % worse, under a stress condition that the
/// paper's gains (or the configured ones) pass; None when they hold up.
fn fragility(
    under: &[Option<f64>],
    paper_stress: &[Option<f64>],
    base_stress: &[Option<f64>],
    conditions: &[Condition],
) -> Option<String> {
    [
        ("the paper's", paper_stress),
        ("the configured", base_stress),
    ]
    .into_iter()
    .find_map(|(whose, reference)| {
        under
            .iter()
            .zip(reference)
            .zip(conditions)
            .find_map(|((mine, theirs), (name, _))| match (mine, theirs) {
                (None, Some(_)) => Some(format!("refused under {name}, which {whose} gains pass")),
                (Some(m), Some(t)) if *m > 1.1 * t => Some(format!(
                    "fragile under {name}: {m:.3} µm where {whose} gains give {t:.3} µm"
                )),
                _ => None,
            })
    })
}

/// Of the three best candidates (those scoring below `to_beat`), the first that is not
/// fragile under stress against `[paper, base]`, with its figures under each stress; each
/// fragile one is marked refused.
fn first_robust(
    tried: &mut [(Trial, Option<Vec<ErrorSummary>>)],
    to_beat: f64,
    under_all: &dyn Fn(&Gains) -> Vec<Option<f64>>,
    [paper_stress, base_stress]: [&[Option<f64>]; 2],
    conditions: &[Condition],
) -> Option<(usize, Vec<Option<f64>>)> {
    for i in best_first(tried, to_beat).into_iter().take(3) {
        let under = under_all(&tried[i].0.gains);
        match fragility(&under, paper_stress, base_stress, conditions) {
            Some(why) => tried[i].0.refused = Some(why),
            None => return Some((i, under)),
        }
    }
    None
}

/// The candidates that scored below `to_beat`, best first.
fn best_first(tried: &[(Trial, Option<Vec<ErrorSummary>>)], to_beat: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..tried.len())
        .filter(|&i| tried[i].0.score.is_some_and(|s| s < to_beat))
        .collect();
    order.sort_by(|&a, &b| {
        let s = |i: usize| tried[i].0.score.unwrap_or(f64::INFINITY);
        s(a).total_cmp(&s(b))
    });
    order
}

/// Each stress condition's figure with the chosen, the configured and the paper's gains.
fn robustness(
    conditions: &[Condition],
    chosen: &[Option<f64>],
    base: &[Option<f64>],
    paper: &[Option<f64>],
) -> Vec<Stress> {
    conditions
        .iter()
        .zip(chosen.iter().zip(base).zip(paper))
        .map(|((name, _), ((mine, base), paper))| Stress {
            condition: name.clone(),
            chosen_um: *mine,
            base_um: *base,
            paper_um: *paper,
        })
        .collect()
}

/// Searches the gains; `progress(done, budget)` after each candidate.
pub fn tune(
    config: &Config,
    options: &TuneOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<TuneReport, String> {
    let base_gains = Gains::of(&config.control);
    let base_margin = margin(&config.control, 4.0);
    let robots = robots(
        config,
        options.robots.max(1),
        options.seed,
        options.tolerance_m,
    );
    let circles = &options.circles;
    let base_errors = evaluate(&base_gains, &robots, circles, options.threads)
        .ok_or("the base gains do not run on these robots: fix the configuration first")?;
    let base = Trial {
        gains: base_gains,
        margin: base_margin,
        score: Some(1.0),
        refused: None,
    };
    let paper_gains = Gains::of(&Config::paper_gains().map_err(|e| e.to_string())?.control);
    // Tuning from the paper's gains: they are the base, not run twice.
    let paper_errors = match paper_gains == base_gains {
        true => Some(base_errors.clone()),
        false => evaluate(&paper_gains, &robots, circles, options.threads),
    };
    let paper = Trial {
        gains: paper_gains,
        margin: margin(&paper_gains.applied(&config.control), 4.0),
        score: paper_errors.as_ref().map(|e| relative(e, &base_errors)),
        refused: None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x6761_696e);
    let mut tried: Vec<(Trial, Option<Vec<ErrorSummary>>)> = Vec::new();
    // Configured gains below the margin (e.g. 10 kHz gains at 1 kHz) are no fallback.
    let base_passes = base_margin >= options.min_margin;
    let to_beat = if base_passes { 1.0 } else { f64::INFINITY };
    let mut best = (base_gains, to_beat);
    for i in 0..options.budget {
        let gains = candidate(&mut rng, i, options.budget, &best.0, config.control.rate_hz);
        let m = margin(&gains.applied(&config.control), 4.0);
        let trial = trial(gains, m, options, &robots, &base_errors);
        if let Some(score) = trial.0.score.filter(|&score| score < best.1) {
            best = (gains, score);
        }
        tried.push(trial);
        progress(i + 1, options.budget);
    }
    // The best few, stressed; the first that is not fragile wins (else the base gains).
    let stress_robots = &robots[..robots.len().min(4)];
    let conditions = stresses(config);
    let under_all = |gains: &Gains| -> Vec<Option<f64>> {
        conditions
            .iter()
            .map(|(_, c)| stressed(gains, c.as_ref(), stress_robots, circles, options.threads))
            .collect()
    };
    let base_stress = under_all(&base_gains);
    let paper_stress = match paper_gains == base_gains {
        true => base_stress.clone(),
        false => under_all(&paper_gains),
    };
    let chosen = first_robust(
        &mut tried,
        to_beat,
        &under_all,
        [&paper_stress, &base_stress],
        &conditions,
    );
    let (chosen, chosen_errors, chosen_stress) = match chosen {
        Some((i, under)) => (
            tried[i].0.clone(),
            tried[i].1.clone().unwrap_or_default(),
            under,
        ),
        None if base_passes => (base.clone(), base_errors.clone(), base_stress.clone()),
        None => {
            return Err(format!(
                "the configured gains have a stability margin of {base_margin:.2} at {} Hz, below the required {:.2}, and none of the {} candidates passed it and held up under stress: raise --budget, or lower --margin",
                config.control.rate_hz, options.min_margin, options.budget
            ))
        }
    };
    let robustness = robustness(&conditions, &chosen_stress, &base_stress, &paper_stress);
    Ok(TuneReport {
        rate_hz: config.control.rate_hz,
        estimate_delay_steps: config.control.estimate_delay_steps,
        robots: robots.len(),
        chosen_errors: per_circle(&chosen_errors, circles),
        base_errors: per_circle(&base_errors, circles),
        paper_errors: paper_errors.map_or_else(Vec::new, |e| per_circle(&e, circles)),
        base,
        paper,
        chosen,
        robustness,
        tried: tried.into_iter().map(|(t, _)| t).collect(),
    })
}
