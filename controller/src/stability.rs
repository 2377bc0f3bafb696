//! Stability check of the DOB loop at the configured rate (docs/control.md §5).
//!
//! One axis of the loop as it is implemented, linearised: a mass M driven through a zero-order
//! hold, position sampled every Ts, the pseudo-derivative for velocity, the critically damped
//! PD u = Mn·(−Kp·y − Kv·v), and the DOB whose estimate reaches the controller `delay` samples
//! late. The velocity filter and the DOB are the very types the observer and the controller
//! run ([`PseudoDerivative`], [`DobLowPass`], on a scalar): a change to either reaches the
//! check. The state-transition matrix of that exact discrete loop is built column by column
//! and the loop is stable when its spectral radius is below one. Kinematic terms drop out of
//! this analysis; the inertia ratio Mn/M carries the model error.

use nalgebra::DMatrix;
use panto_model::filter::{DobLowPass, PseudoDerivative};
use panto_model::ControlParams;

/// One operating point of the 1-DOF analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSpec {
    pub period_s: f64,
    pub kp_per_s2: f64,
    pub kv_per_s: f64,
    pub dob_gain_rad_s: f64,
    pub velocity_filter_rad_s: f64,
    /// Nominal over actual inertia Mn/M.
    pub inertia_ratio: f64,
    pub delay_steps: usize,
    pub dob: bool,
}

impl LoopSpec {
    /// The configured loop at inertia ratio `inertia_ratio`, DOB on.
    pub fn from_control(control: &ControlParams, inertia_ratio: f64) -> Self {
        LoopSpec {
            period_s: control.period_s(),
            kp_per_s2: control.kp_per_s2,
            kv_per_s: control.kv_per_s,
            dob_gain_rad_s: control.dob_gain_rad_s,
            velocity_filter_rad_s: control.velocity_filter_rad_s,
            inertia_ratio,
            delay_steps: control.estimate_delay_steps as usize,
            dob: true,
        }
    }

    /// Critically damped PD at natural frequency `wn_rad_s`.
    pub fn critically_damped(mut self, wn_rad_s: f64) -> Self {
        self.kp_per_s2 = wn_rad_s * wn_rad_s;
        self.kv_per_s = 2.0 * wn_rad_s;
        self
    }

    /// State: [y, w, y_prev, v_prev, z_prev, u_prev, d̂_{k−1} … d̂_{k−delay}], M = 1.
    fn dimension(&self) -> usize {
        6 + self.delay_steps
    }

    /// One sample of the loop applied to state `s`, with the filters the nodes run.
    fn step(&self, s: &[f64]) -> Vec<f64> {
        let ts = self.period_s;
        let mn = self.inertia_ratio;
        let (y, w, y_prev, v_prev, z_prev, u_prev) = (s[0], s[1], s[2], s[3], s[4], s[5]);
        let history = &s[6..];
        let v =
            PseudoDerivative::with_state(self.velocity_filter_rad_s, ts, y_prev, v_prev).update(y);
        let mut dob = DobLowPass::with_state(self.dob_gain_rad_s, ts, z_prev);
        let d_hat = dob.update(u_prev, &mn, v);
        let z = dob.state();
        let compensation = match (self.dob, self.delay_steps) {
            (false, _) => 0.0,
            (true, 0) => d_hat,
            (true, d) => history[d - 1],
        };
        let u = mn * (-self.kp_per_s2 * y - self.kv_per_s * v) + compensation;
        // Exact zero-order-hold update of the unit mass.
        let mut next = vec![y + ts * w + 0.5 * ts * ts * u, w + ts * u, y, v, z, u];
        if self.delay_steps > 0 {
            next.push(d_hat);
            next.extend_from_slice(&history[..self.delay_steps - 1]);
        }
        next
    }

    /// Spectral radius of the loop's state-transition matrix (< 1: stable).
    pub fn spectral_radius(&self) -> f64 {
        let n = self.dimension();
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut unit = vec![0.0; n];
        for col in 0..n {
            unit[col] = 1.0;
            for (row, value) in self.step(&unit).into_iter().enumerate() {
                a[(row, col)] = value;
            }
            unit[col] = 0.0;
        }
        // Absurd gains (from a request) give absurd entries: refuse them as unstable rather than
        // iterate on them, and bound the Schur iteration (nalgebra's default is unbounded).
        if !a.iter().all(|v| v.is_finite()) {
            return f64::INFINITY;
        }
        match a.try_schur(f64::EPSILON, SCHUR_MAX_ITERATIONS) {
            Some(schur) => schur
                .complex_eigenvalues()
                .iter()
                .map(|l| l.norm())
                .fold(0.0, f64::max),
            None => f64::INFINITY,
        }
    }

    pub fn is_stable(&self) -> bool {
        let rho = self.spectral_radius();
        rho.is_finite() && rho < 1.0
    }
}

/// Iterations the eigenvalue search may take before the loop is called unstable.
const SCHUR_MAX_ITERATIONS: usize = 10_000;

/// Why the configured loop is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "control.rate_hz: at {rate_hz} Hz with Kp = {kp}, Kv = {kv} and {delay} sample(s) of estimate \
     delay the DOB loop is unstable for Mn/M = {ratio:.2} (spectral radius {radius:.4}); raise the \
     rate, lower the gains or turn the DOB off"
)]
pub struct StabilityError {
    pub rate_hz: f64,
    pub kp: f64,
    pub kv: f64,
    pub delay: u32,
    pub ratio: f64,
    pub radius: f64,
}

/// Checks the configured DOB loop over the inertia ratios Mn/M of
/// `control.stability_inertia_ratio`.
pub fn check(control: &ControlParams) -> Result<(), StabilityError> {
    let [low, high] = control.stability_inertia_ratio;
    let points = 25;
    for i in 0..points {
        let ratio = low * (high / low).powf(f64::from(i) / f64::from(points - 1));
        let spec = LoopSpec::from_control(control, ratio);
        let radius = spec.spectral_radius();
        if radius.is_nan() || radius >= 1.0 {
            return Err(StabilityError {
                rate_hz: control.rate_hz,
                kp: control.kp_per_s2,
                kv: control.kv_per_s,
                delay: control.estimate_delay_steps,
                ratio,
                radius,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(period_s: f64, delay_steps: usize) -> LoopSpec {
        LoopSpec {
            period_s,
            kp_per_s2: 1.0e4,
            kv_per_s: 200.0,
            dob_gain_rad_s: 628.0,
            velocity_filter_rad_s: 314.0,
            inertia_ratio: 1.0,
            delay_steps,
            dob: true,
        }
    }

    /// Largest inertia-ratio interval around 1 that stays stable, by bisection on each side.
    fn ratio_range(s: LoopSpec) -> (f64, f64) {
        let stable = |r: f64| {
            LoopSpec {
                inertia_ratio: r,
                ..s
            }
            .is_stable()
        };
        let bisect = |mut inside: f64, mut outside: f64| {
            for _ in 0..40 {
                let mid = (inside * outside).sqrt();
                if stable(mid) {
                    inside = mid
                } else {
                    outside = mid
                }
            }
            inside
        };
        (bisect(1.0, 1e-3), bisect(1.0, 1e3))
    }

    #[test]
    fn ten_khz_default_loop_is_stable_with_margin() {
        for d in [0, 1] {
            assert!(spec(1e-4, d).is_stable(), "d = {d}");
            let (lo, hi) = ratio_range(spec(1e-4, d));
            assert!(lo < 0.3 && hi > 2.5, "d = {d}: Mn/M in [{lo:.2}, {hi:.2}]");
        }
    }

    #[test]
    fn one_khz_is_much_less_robust_than_ten_khz() {
        let (lo10, hi10) = ratio_range(spec(1e-4, 1));
        let (lo1, hi1) = ratio_range(spec(1e-3, 1));
        assert!(
            hi1 / lo1 < 0.5 * hi10 / lo10,
            "1 kHz [{lo1:.2}, {hi1:.2}] vs 10 kHz [{lo10:.2}, {hi10:.2}]"
        );
    }

    #[test]
    fn gains_too_high_for_the_rate_are_unstable() {
        assert!(!spec(1e-3, 1).critically_damped(400.0).is_stable());
        assert!(!spec(1e-4, 1).critically_damped(4000.0).is_stable());
        // Without the DOB a plain PD on a unit mass is stable at the default gains.
        assert!(LoopSpec {
            dob: false,
            ..spec(1e-3, 1)
        }
        .is_stable());
    }

    #[test]
    fn check_reports_the_failing_ratio() {
        let mut control = panto_model::Config::paper_gains().unwrap().control;
        assert!(check(&control).is_ok());
        // The paper's gains at 1 kHz: one sample of estimate delay leaves no margin.
        control.rate_hz = 1000.0;
        let err = check(&control).unwrap_err();
        assert!(err.to_string().starts_with("control.rate_hz"), "{err}");
        assert!(err.ratio > 1.0, "{err}");
        // Co-located observer (d = 0) at 1 kHz passes for ±30 % inertia error.
        control.estimate_delay_steps = 0;
        assert!(check(&control).is_ok());
    }

    /// Largest critically damped ωn (1 rad/s steps) that is stable at Mn/M = 1.
    fn max_wn(s: LoopSpec) -> f64 {
        let mut wn = 10.0;
        while s.critically_damped(wn + 1.0).is_stable() && wn < 5000.0 {
            wn += 1.0;
        }
        wn
    }

    /// The figures of docs/control.md §5 (printed with --nocapture).
    #[test]
    fn reproduces_science_figures() {
        // 10 kHz: stable up to ωn ≈ 165 rad/s; one sample of delay costs little.
        let wn = max_wn(spec(1e-4, 0));
        assert!((150.0..=185.0).contains(&wn), "10 kHz ωn max {wn}");
        let (lo, hi) = ratio_range(spec(1e-4, 1));
        assert!(lo < 0.15 && hi > 3.3, "10 kHz d = 1: [{lo:.3}, {hi:.3}]");
        // 1 kHz: marginal, ωn ≤ ~100 and Mn/M in [0.19, 1.38].
        let (lo, hi) = ratio_range(spec(1e-3, 0));
        assert!(
            (lo - 0.19).abs() < 0.02 && (hi - 1.38).abs() < 0.05,
            "1 kHz d = 0: [{lo:.3}, {hi:.3}]"
        );
        let wn = max_wn(spec(1e-3, 0));
        assert!((95.0..=125.0).contains(&wn), "1 kHz ωn max {wn}");
        // 1 kHz with one sample of delay: no margin left above Mn/M = 1.
        let (_, hi) = ratio_range(spec(1e-3, 1));
        assert!(hi < 1.05, "1 kHz d = 1: upper Mn/M {hi:.3}");
        for (ts, d) in [(1e-4, 0), (1e-4, 1), (1e-3, 0), (1e-3, 1)] {
            let (lo, hi) = ratio_range(spec(ts, d));
            println!(
                "Ts = {ts:e} s, d = {d}: Mn/M in [{lo:.3}, {hi:.3}] at ωn = 100, stable to ωn = {}",
                max_wn(spec(ts, d))
            );
        }
    }

    /// The check's one-step map and the filters as the observer and the controller run them
    /// (2-vectors, the inertia a matrix) agree to the bit on the unit-mass loop, from any state:
    /// the check analyses the loop that runs.
    #[test]
    fn the_checks_map_is_the_running_filters_to_the_bit() {
        use nalgebra::{Matrix2, Vector2};
        let control = panto_model::Config::default_config().unwrap().control;
        let spec = LoopSpec {
            delay_steps: 0,
            ..LoopSpec::from_control(&control, 0.8)
        };
        let ts = spec.period_s;
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut draw = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..100 {
            let state: Vec<f64> = (0..6).map(|_| draw() * 1e-3).collect();
            let (y, w, y_prev, v_prev, z_prev, u_prev) =
                (state[0], state[1], state[2], state[3], state[4], state[5]);
            let mapped = spec.step(&state);
            // The running filters on both axes of the plane.
            let both = |x: f64| Vector2::new(x, x);
            let mut velocity = panto_model::filter::PseudoDerivative::with_state(
                spec.velocity_filter_rad_s,
                ts,
                both(y_prev),
                both(v_prev),
            );
            let v = velocity.update(both(y));
            // The observer's DobFilter is this type on 2-vectors.
            let mut dob =
                panto_model::filter::DobLowPass::with_state(spec.dob_gain_rad_s, ts, both(z_prev));
            let mass = Matrix2::from_diagonal(&both(spec.inertia_ratio));
            let d_hat = dob.update(both(u_prev), &mass, v);
            let u = (v * -spec.kv_per_s + both(y) * -spec.kp_per_s2) * spec.inertia_ratio + d_hat;
            for axis in 0..2 {
                let ran = [
                    y + ts * w + 0.5 * ts * ts * u[axis],
                    w + ts * u[axis],
                    y,
                    v[axis],
                    dob.state()[axis],
                    u[axis],
                ];
                let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&mapped),
                    bits(&ran),
                    "axis {axis}: {mapped:?} vs {ran:?}"
                );
            }
        }
    }
}
