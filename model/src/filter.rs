//! The two filters of the control loop, each defined once and generic over what it filters (a
//! joint or task 2-vector in the observer and the controller, a scalar in the stability check's
//! one-axis model), so that the check analyses the very recursions that run:
//!
//! - [`PseudoDerivative`]: the velocity filter g·s/(s + g), discretised with Tustin:
//!   v_k = a·v_{k−1} + b·(x_k − x_{k−1}), a = (2 − g·Ts)/(2 + g·Ts), b = 2g/(2 + g·Ts);
//! - [`DobLowPass`]: the disturbance observer's first-order low-pass on momentum, discretised
//!   with backward Euler: with p = g·M·v, z_k = (z_{k−1} + g·Ts·(u + p))/(1 + g·Ts) and the
//!   estimate d̂_k = z_k − p (u: the effort applied over the last period less the modelled
//!   terms, M the nominal inertia, v the filtered velocity).

use std::ops::{Add, Div, Mul, Sub};

use nalgebra::{Matrix2, Vector2};

/// What the filters filter: a scalar, or a vector of the plane.
pub trait Signal:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<f64, Output = Self> + Div<f64, Output = Self>
{
    fn zero() -> Self;
}

impl Signal for f64 {
    fn zero() -> f64 {
        0.0
    }
}

impl Signal for Vector2<f64> {
    fn zero() -> Self {
        Vector2::zeros()
    }
}

/// An inertia applied to a velocity of the signal's kind: the 2×2 inertia matrix on a
/// 2-vector, a scalar inertia on a scalar.
pub trait Inertia<S> {
    fn times(&self, velocity: S) -> S;
}

impl Inertia<Vector2<f64>> for Matrix2<f64> {
    #[inline(always)]
    fn times(&self, velocity: Vector2<f64>) -> Vector2<f64> {
        self * velocity
    }
}

impl Inertia<f64> for f64 {
    #[inline(always)]
    fn times(&self, velocity: f64) -> f64 {
        self * velocity
    }
}

/// Velocity of a sampled signal (joint angles, a task-space position, one axis of either).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PseudoDerivative<S = Vector2<f64>> {
    a: f64,
    b: f64,
    previous: Option<S>,
    velocity: S,
}

impl<S: Signal> PseudoDerivative<S> {
    /// Cut-off `cutoff_rad_s` at sample period `period_s`.
    pub fn new(cutoff_rad_s: f64, period_s: f64) -> Self {
        let gt = cutoff_rad_s * period_s;
        PseudoDerivative {
            a: (2.0 - gt) / (2.0 + gt),
            b: 2.0 * cutoff_rad_s / (2.0 + gt),
            previous: None,
            velocity: S::zero(),
        }
    }

    /// The filter in a given state: the previous sample and the velocity it gave (the
    /// stability check builds its one-step map from states like this).
    pub fn with_state(cutoff_rad_s: f64, period_s: f64, previous: S, velocity: S) -> Self {
        PseudoDerivative {
            previous: Some(previous),
            velocity,
            ..PseudoDerivative::new(cutoff_rad_s, period_s)
        }
    }

    /// Feeds sample x_k and returns v_k. The first sample after a reset gives zero velocity.
    #[inline]
    pub fn update(&mut self, x: S) -> S {
        if let Some(prev) = self.previous {
            self.velocity = self.velocity * self.a + (x - prev) * self.b;
        }
        self.previous = Some(x);
        self.velocity
    }

    pub fn velocity(&self) -> S {
        self.velocity
    }

    /// Restarts from rest: the next sample is taken as the new starting point.
    pub fn reset(&mut self) {
        self.previous = None;
        self.velocity = S::zero();
    }
}

/// The disturbance observer's low-pass on momentum: the estimate of the effort the model does
/// not explain (joint space, eq. 24-25; task space, eq. 31-32).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DobLowPass<S = Vector2<f64>> {
    gain_rad_s: f64,
    period_s: f64,
    z: S,
    estimate: S,
}

impl<S: Signal> DobLowPass<S> {
    pub fn new(gain_rad_s: f64, period_s: f64) -> Self {
        DobLowPass {
            gain_rad_s,
            period_s,
            z: S::zero(),
            estimate: S::zero(),
        }
    }

    /// The filter with its state z (as the stability check's map sets it).
    pub fn with_state(gain_rad_s: f64, period_s: f64, z: S) -> Self {
        DobLowPass {
            z,
            ..DobLowPass::new(gain_rad_s, period_s)
        }
    }

    /// One update with the generalised effort `u` applied over the last period (minus the
    /// modelled nonlinear terms), the nominal inertia `mass` and the velocity `v`.
    #[inline]
    pub fn update(&mut self, u: S, mass: &impl Inertia<S>, v: S) -> S {
        let g = self.gain_rad_s;
        let gts = g * self.period_s;
        let momentum = mass.times(v) * g;
        self.z = (self.z + (u + momentum) * gts) / (1.0 + gts);
        self.estimate = self.z - momentum;
        self.estimate
    }

    pub fn estimate(&self) -> S {
        self.estimate
    }

    /// The state z (after an update: the one the next update starts from).
    pub fn state(&self) -> S {
        self.z
    }

    /// Keeps the estimate but forgets the state tied to the old velocity: the next update
    /// starts from `estimate` at velocity zero.
    pub fn hold(&mut self) {
        self.z = self.estimate;
    }

    pub fn reset(&mut self) {
        self.z = S::zero();
        self.estimate = S::zero();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_to_the_slope_of_a_ramp() {
        let ts = 1e-4;
        let mut f = PseudoDerivative::new(314.0, ts);
        let slope = Vector2::new(0.5, -2.0);
        let mut v = Vector2::zeros();
        for k in 0..2000 {
            v = f.update(slope * (f64::from(k) * ts));
        }
        assert!((v - slope).norm() < 1e-9, "v = {v}");
    }

    #[test]
    fn first_sample_gives_zero_and_reset_restarts() {
        let mut f = PseudoDerivative::new(314.0, 1e-4);
        assert_eq!(f.update(Vector2::new(1.0, 1.0)), Vector2::zeros());
        assert!(f.update(Vector2::new(1.1, 1.0))[0] > 0.0);
        f.reset();
        assert_eq!(f.update(Vector2::new(5.0, 5.0)), Vector2::zeros());
    }
}
