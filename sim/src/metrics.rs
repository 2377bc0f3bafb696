//! Tracking-error statistics: absolute error and offset-removed ("shape") error.

use nalgebra::Vector2;
use serde::Serialize;

/// Accumulates error vectors e = actual − reference.
#[derive(Debug, Clone, Default)]
pub struct ErrorStats {
    n: u64,
    sum: Vector2<f64>,
    sum_sq: f64,
    max: f64,
    errors: Vec<Vector2<f64>>,
}

/// Summary of one run's tracking error, in micrometres.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ErrorSummary {
    pub samples: u64,
    pub rms_um: f64,
    pub max_um: f64,
    /// RMS of the error after removing its mean (the constant offset).
    pub shape_rms_um: f64,
    pub shape_max_um: f64,
    /// The mean error vector (x, y).
    pub offset_um: [f64; 2],
}

impl ErrorStats {
    pub fn with_capacity(n: usize) -> Self {
        ErrorStats {
            errors: Vec::with_capacity(n),
            ..Default::default()
        }
    }

    pub fn push(&mut self, error: Vector2<f64>) {
        self.n += 1;
        self.sum += error;
        self.sum_sq += error.norm_squared();
        self.max = self.max.max(error.norm());
        self.errors.push(error);
    }

    pub fn summary(&self) -> ErrorSummary {
        if self.n == 0 {
            return ErrorSummary {
                samples: 0,
                rms_um: 0.0,
                max_um: 0.0,
                shape_rms_um: 0.0,
                shape_max_um: 0.0,
                offset_um: [0.0; 2],
            };
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let (shape_sq, shape_max) = self
            .errors
            .iter()
            .map(|e| (e - mean).norm())
            .fold((0.0, 0.0f64), |(sq, mx), d| (sq + d * d, mx.max(d)));
        let um = 1e6;
        ErrorSummary {
            samples: self.n,
            rms_um: (self.sum_sq / n).sqrt() * um,
            max_um: self.max * um,
            shape_rms_um: (shape_sq / n).sqrt() * um,
            shape_max_um: shape_max * um,
            offset_um: [mean[0] * um, mean[1] * um],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_shape_are_separated() {
        let mut s = ErrorStats::default();
        for i in 0..4 {
            let a = f64::from(i) * std::f64::consts::FRAC_PI_2;
            s.push(Vector2::new(100e-6, 0.0) + 1e-6 * Vector2::new(a.cos(), a.sin()));
        }
        let m = s.summary();
        assert!((m.offset_um[0] - 100.0).abs() < 1e-9 && m.offset_um[1].abs() < 1e-9);
        assert!((m.shape_rms_um - 1.0).abs() < 1e-9 && (m.shape_max_um - 1.0).abs() < 1e-9);
        assert!((m.max_um - 101.0).abs() < 1e-9);
        assert_eq!(ErrorStats::default().summary().samples, 0);
    }
}
