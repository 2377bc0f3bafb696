//! What putting the observer on other hardware costs: for each estimate delay d (the
//! controller uses Estimate(k − d)), the best task-dob error the tuner finds at each rate, the
//! gains retuned for that d, beside the joint-space measurement's error on the same robots.
//!
//! The search is [`crate::tune`]'s, scored on the absolute error (the base gains may not even
//! be stable at a long delay): the mean over robots of (RMS + max)/2 on one circle.

use panto_controller::Case;
use panto_model::Config;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::experiment::{run_case, CircleSpec};
use crate::tune::{self, Gains};

#[derive(Debug, Clone)]
pub struct DelayOptions {
    pub rates_hz: Vec<f64>,
    pub delays: Vec<u32>,
    /// Candidates per delay at the fastest rate; a slower rate gets proportionally more (each
    /// of its runs has fewer steps), at most ten times as many: the same CPU time per rate.
    pub budget: usize,
    pub robots: usize,
    pub circle: CircleSpec,
    pub seed: u64,
    pub min_margin: f64,
    pub tolerance_m: f64,
    pub threads: usize,
}

/// The best gains found at one rate and delay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DelayPoint {
    pub rate_hz: f64,
    pub delay_steps: u32,
    pub delay_ms: f64,
    /// None: no candidate passed the stability check with the margin.
    pub gains: Option<Gains>,
    pub margin: f64,
    pub mean_rms_um: f64,
    pub mean_max_um: f64,
}

/// The joint-space measurement (joint-pd: its error is the kinematic error, whatever the gains
/// or the delay) at one rate: what the task-space loop is compared with.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointSpace {
    pub rate_hz: f64,
    pub mean_rms_um: f64,
    pub mean_max_um: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DelayStudy {
    pub circle: String,
    pub robots: usize,
    pub joint_space: Vec<JointSpace>,
    pub points: Vec<DelayPoint>,
}

impl DelayStudy {
    /// The longest delay at `rate_hz` whose task-dob RMS is at least `factor` times below the
    /// joint-space measurement's, counting up from 0 without a gap.
    pub fn longest_delay_beating(&self, rate_hz: f64, factor: f64) -> Option<u32> {
        let joint = self.joint_space.iter().find(|j| j.rate_hz == rate_hz)?;
        self.points
            .iter()
            .filter(|p| p.rate_hz == rate_hz)
            .take_while(|p| p.gains.is_some() && p.mean_rms_um * factor <= joint.mean_rms_um)
            .map(|p| p.delay_steps)
            .last()
    }
}

/// Runs the study; `progress(done, total)` after each (rate, delay).
pub fn study(
    config: &Config,
    options: &DelayOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<DelayStudy, String> {
    let circles = std::slice::from_ref(&options.circle);
    let total = options.rates_hz.len() * options.delays.len();
    let mut points = Vec::with_capacity(total);
    let mut joint_space = Vec::new();
    let fastest = options.rates_hz.iter().copied().fold(0.0, f64::max);
    for &rate_hz in &options.rates_hz {
        let budget = ((options.budget as f64 * (fastest / rate_hz).clamp(1.0, 10.0)).round()
            as usize)
            .max(1);
        let mut at_rate = *config;
        at_rate.control.rate_hz = rate_hz;
        let robots = tune::robots(
            &at_rate,
            options.robots.max(1),
            options.seed,
            options.tolerance_m,
        );
        let joint: Vec<_> = robots
            .iter()
            .map(|r| {
                let mut c = r.config;
                c.control.rate_hz = rate_hz;
                run_case(&c, Case::JointPd, &options.circle, r.seed).map(|res| res.error)
            })
            .collect::<Result<_, _>>()
            .map_err(|e| format!("joint-space reference at {rate_hz} Hz: {e}"))?;
        let n = joint.len().max(1) as f64;
        joint_space.push(JointSpace {
            rate_hz,
            mean_rms_um: joint.iter().map(|e| e.rms_um).sum::<f64>() / n,
            mean_max_um: joint.iter().map(|e| e.max_um).sum::<f64>() / n,
        });
        // The best of one delay seeds the next one's local search.
        let mut best = Gains::of(&config.control);
        for &d in &options.delays {
            let mut here = robots.clone();
            for r in &mut here {
                r.config.control.rate_hz = rate_hz;
                r.config.control.estimate_delay_steps = d;
            }
            let control = here[0].config.control;
            let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ u64::from(d) ^ rate_hz as u64);
            let mut found: Option<(Gains, f64, f64, f64)> = None;
            for i in 0..budget {
                let gains = match i {
                    0 => best,
                    i => tune::candidate(&mut rng, i, budget, &best, rate_hz),
                };
                let margin = tune::margin(&gains.applied(&control), 4.0);
                if margin < options.min_margin {
                    continue;
                }
                let Some(errors) = tune::evaluate(&gains, &here, circles, options.threads) else {
                    continue;
                };
                let n = errors.len().max(1) as f64;
                let rms = errors.iter().map(|e| e.rms_um).sum::<f64>() / n;
                let max = errors.iter().map(|e| e.max_um).sum::<f64>() / n;
                if found.is_none_or(|(_, _, r, m)| rms + max < r + m) {
                    found = Some((gains, margin, rms, max));
                }
            }
            if let Some((gains, _, _, _)) = found {
                best = gains;
            }
            points.push(DelayPoint {
                rate_hz,
                delay_steps: d,
                delay_ms: f64::from(d) * 1e3 / rate_hz,
                gains: found.map(|f| f.0),
                margin: found.map_or(0.0, |f| f.1),
                mean_rms_um: found.map_or(f64::NAN, |f| f.2),
                mean_max_um: found.map_or(f64::NAN, |f| f.3),
            });
            progress(points.len(), total);
        }
    }
    Ok(DelayStudy {
        circle: options.circle.name.clone(),
        robots: options.robots.max(1),
        joint_space,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_delay_gets_stable_gains_and_the_table_compares_with_joint_space() {
        let mut config = Config::default_config().unwrap();
        config.trajectory.turns = 1.2;
        let options = DelayOptions {
            rates_hz: vec![1000.0],
            delays: vec![0, 1, 2],
            budget: 4,
            robots: 1,
            circle: "d100um".parse().unwrap(),
            seed: 2,
            min_margin: 1.2,
            tolerance_m: 0.2e-3,
            threads: 0,
        };
        let study = study(&config, &options, &|_, _| {}).unwrap();
        assert_eq!(study.points.len(), 3);
        for p in &study.points {
            if let Some(g) = p.gains {
                let mut control = config.control;
                control.rate_hz = 1000.0;
                control.estimate_delay_steps = p.delay_steps;
                assert!(
                    panto_controller::stability::check(&g.applied(&control)).is_ok(),
                    "{p:?}"
                );
                assert!(p.margin >= 1.2 && p.mean_rms_um.is_finite(), "{p:?}");
            }
        }
        assert_eq!(study.joint_space.len(), 1);
        assert!(
            study.joint_space[0].mean_rms_um > 50.0,
            "{:?}",
            study.joint_space
        );
        let d = study.longest_delay_beating(1000.0, 10.0);
        assert!(d.is_some(), "{study:?}");
    }
}
