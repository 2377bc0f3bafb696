//! The pseudo-derivative velocity filter g·s/(s + g), discretised with Tustin
//! (SCIENCE.md §5): v_k = a·v_{k−1} + b·(x_k − x_{k−1}).

use nalgebra::Vector2;

/// Velocity of a sampled 2-vector signal (joint angles or a task-space position).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PseudoDerivative {
    a: f64,
    b: f64,
    previous: Option<Vector2<f64>>,
    velocity: Vector2<f64>,
}

impl PseudoDerivative {
    /// Cut-off `cutoff_rad_s` at sample period `period_s`.
    pub fn new(cutoff_rad_s: f64, period_s: f64) -> Self {
        let gt = cutoff_rad_s * period_s;
        PseudoDerivative {
            a: (2.0 - gt) / (2.0 + gt),
            b: 2.0 * cutoff_rad_s / (2.0 + gt),
            previous: None,
            velocity: Vector2::zeros(),
        }
    }

    /// Feeds sample x_k and returns v_k. The first sample after a reset gives zero velocity.
    #[inline]
    pub fn update(&mut self, x: Vector2<f64>) -> Vector2<f64> {
        if let Some(prev) = self.previous {
            self.velocity = self.a * self.velocity + self.b * (x - prev);
        }
        self.previous = Some(x);
        self.velocity
    }

    pub fn velocity(&self) -> Vector2<f64> {
        self.velocity
    }

    /// Restarts from rest: the next sample is taken as the new starting point.
    pub fn reset(&mut self) {
        self.previous = None;
        self.velocity = Vector2::zeros();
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
