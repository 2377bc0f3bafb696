//! Time-optimal path parameterisation by reachability analysis (TOPP-RA: Pham & Pham, "A New
//! Approach to Time-Optimal Path Parameterization Based on Reachability Analysis", IEEE T-RO
//! 2018).
//!
//! Along a path parameter s sampled at gridpoints s₀ < … < s_N, with x = ṡ² and u = s̈ held
//! constant over each interval (x_{i+1} = x_i + 2Δ_i u_i), every limit is a set of linear
//! inequalities a·u + b·x ≤ c at each gridpoint plus a bound x ≤ x̄. A backward pass computes
//! the controllable sets [0, K_i] (the speeds from which the end can still be reached at rest),
//! a forward pass takes the greatest admissible u at each step while staying inside them. The
//! result is the fastest profile for this discretisation (collocation at the gridpoints).

/// Linear constraints along a path: `per_point` rows `[a, b, c]` (a·u + b·x ≤ c) for each
/// gridpoint, and an upper bound on x at each.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Problem {
    pub s: Vec<f64>,
    pub per_point: usize,
    pub rows: Vec<[f64; 3]>,
    pub x_max: Vec<f64>,
}

/// Where the path cannot be followed at any speed (not even at rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Infeasible {
    pub gridpoint: usize,
}

impl Problem {
    fn rows_at(&self, i: usize) -> &[[f64; 3]] {
        &self.rows[i * self.per_point..(i + 1) * self.per_point]
    }

    /// The interval of u admissible at gridpoint i for x, before the reach constraints.
    fn u_range(&self, i: usize, x: f64) -> (f64, f64) {
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for &[a, b, c] in self.rows_at(i) {
            let rhs = c - b * x;
            if a > 0.0 {
                hi = hi.min(rhs / a);
            } else if a < 0.0 {
                lo = lo.max(rhs / a);
            } else if rhs < -1e-12 * c.abs().max(1e-300) {
                return (f64::INFINITY, f64::NEG_INFINITY);
            }
        }
        (lo, hi)
    }

    /// Whether x at gridpoint i admits a u that reaches [0, reach] at gridpoint i + 1.
    fn reaches(&self, i: usize, x: f64, reach: f64) -> bool {
        let delta = self.s[i + 1] - self.s[i];
        let (lo, hi) = self.u_range(i, x);
        let lo = lo.max(-x / (2.0 * delta));
        let hi = hi.min((reach - x) / (2.0 * delta));
        lo <= hi + 1e-12 * (lo.abs() + hi.abs())
    }

    /// The largest x at gridpoint i from which some admissible u reaches [0, reach] at i + 1.
    ///
    /// Feasibility is h(x) = min(upper bounds on u) − max(lower bounds on u) ≥ 0, each bound
    /// linear in x: h is concave and piecewise linear, so Newton's steps from the right end
    /// (h < 0 there) approach its largest root from above and land on it once they reach its
    /// piece; bisection is the fallback.
    fn largest_controllable(&self, i: usize, reach: f64) -> Result<f64, Infeasible> {
        let top = self.x_max[i];
        if self.reaches(i, top, reach) {
            return Ok(top);
        }
        if !self.reaches(i, 0.0, reach) {
            return Err(Infeasible { gridpoint: i });
        }
        let delta = self.s[i + 1] - self.s[i];
        // h(x) and its slope: every bound is (c − b·x)/a, or the reach's own two.
        let h = |x: f64| {
            let (mut hi, mut hi_slope) = ((reach - x) / (2.0 * delta), -1.0 / (2.0 * delta));
            let (mut lo, mut lo_slope) = (-x / (2.0 * delta), -1.0 / (2.0 * delta));
            for &[a, b, c] in self.rows_at(i) {
                if a > 0.0 {
                    let v = (c - b * x) / a;
                    if v < hi {
                        (hi, hi_slope) = (v, -b / a);
                    }
                } else if a < 0.0 {
                    let v = (c - b * x) / a;
                    if v > lo {
                        (lo, lo_slope) = (v, -b / a);
                    }
                }
            }
            (hi - lo, hi_slope - lo_slope)
        };
        let mut x = top;
        for _ in 0..32 {
            let (value, slope) = h(x);
            if value >= 0.0 {
                break;
            }
            if slope >= 0.0 {
                return Ok(self.bisect(i, reach, top));
            }
            let next = x - value / slope;
            if next.is_nan() || next >= x || next < 0.0 {
                break;
            }
            x = next;
        }
        // The root to rounding: the step back onto the feasible side, if any is needed.
        if self.reaches(i, x, reach) {
            Ok(x)
        } else {
            Ok(self.bisect(i, reach, x))
        }
    }

    /// The largest x in [0, top] that reaches, by bisection (x = 0 does).
    fn bisect(&self, i: usize, reach: f64, top: f64) -> f64 {
        let (mut ok, mut bad) = (0.0, top);
        for _ in 0..60 {
            let mid = 0.5 * (ok + bad);
            if self.reaches(i, mid, reach) {
                ok = mid;
            } else {
                bad = mid;
            }
            if bad - ok <= 1e-14 * bad {
                break;
            }
        }
        ok
    }

    /// x = ṡ² at every gridpoint of the time-optimal profile from rest to rest.
    pub fn solve(&self) -> Result<Vec<f64>, Infeasible> {
        let n = self.s.len();
        if n < 2 {
            return Ok(vec![0.0; n]);
        }
        // Backward: the largest controllable x at each gridpoint.
        let mut reach = vec![0.0; n];
        for i in (0..n - 1).rev() {
            reach[i] = self.largest_controllable(i, reach[i + 1])?;
        }
        reach[0] = 0.0;
        // Forward: the greatest admissible u that stays controllable.
        let mut x = vec![0.0; n];
        for i in 0..n - 1 {
            let delta = self.s[i + 1] - self.s[i];
            let (_, hi) = self.u_range(i, x[i]);
            let u = hi.min((reach[i + 1] - x[i]) / (2.0 * delta));
            x[i + 1] = (x[i] + 2.0 * delta * u).clamp(0.0, reach[i + 1]);
        }
        Ok(x)
    }
}

/// Time from gridpoint to gridpoint of a profile x = ṡ² (constant s̈ over each interval).
pub fn durations(s: &[f64], x: &[f64]) -> Vec<f64> {
    s.windows(2)
        .zip(x.windows(2))
        .map(|(s, x)| 2.0 * (s[1] - s[0]) / (x[0].sqrt() + x[1].sqrt()).max(f64::MIN_POSITIVE))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight 1 m path with |s̈| ≤ 1 and ṡ ≤ 1: accelerate for 1 s over 0.5 m... the
    /// bang-bang profile is known in closed form.
    #[test]
    fn a_double_integrator_gets_the_bang_bang_profile() {
        let n = 1001;
        let s: Vec<f64> = (0..n)
            .map(|i| f64::from(i) / f64::from(n - 1) * 4.0)
            .collect();
        let rows: Vec<[f64; 3]> = (0..n)
            .flat_map(|_| [[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
            .collect();
        let problem = Problem {
            s: s.clone(),
            per_point: 2,
            rows,
            x_max: vec![1.0; n as usize],
        };
        let x = problem.solve().unwrap();
        let total: f64 = durations(&s, &x).iter().sum();
        // 1 s up to speed (0.5 m), 3 m at speed, 1 s down: 5 s.
        assert!((total - 5.0).abs() < 1e-9, "{total}");
        assert_eq!(x[0], 0.0);
        assert_eq!(*x.last().unwrap(), 0.0);
        // Unreachable at rest: an infeasible gridpoint is named.
        let stuck = Problem {
            rows: vec![[0.0, 1.0, -1.0]; 2 * n as usize],
            ..problem
        };
        assert!(stuck.solve().is_err());
    }
}
