//! The feedback-stabilised inverse-kinematics integrator (paper eq. 14–17, SCIENCE.md §6).
//!
//! q_k = q_{k−1} + J⁻¹(q_{k−1})·[(x_k − x_{k−1}) + k·Ts·e_{k−1}],  e = x − Φ(q),
//! i.e. q̇ = J⁻¹(ẋ + k·e) with the finite difference of x as feed-forward. The error obeys
//! e_k = (1 − k·Ts)·e_{k−1} to first order, so it cannot grow with time as a plain integration
//! of ẋ = J q̇ would. Fed with the reference it gives q_d; fed with the PSD reading it gives the
//! equivalent joint position q_x, in which the kinematic error cancels (eq. 18).

use nalgebra::Vector2;
use panto_model::kinematics::{forward, inverse, KinematicsError, Pose};
use panto_model::Links;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkIntegrator {
    links: Links,
    gain_per_step: f64,
    q: Vector2<f64>,
    x_prev: Vector2<f64>,
    /// The loop closed at `q`, once asked for: the controller's pose this step is the next
    /// update's starting point.
    pose: Option<Pose>,
}

impl IkIntegrator {
    /// Starts at the closed-form solution for `x0` (paper branch).
    pub fn new(
        links: Links,
        gain_per_step: f64,
        x0: Vector2<f64>,
    ) -> Result<Self, KinematicsError> {
        let q = inverse(&links, x0)?;
        Ok(IkIntegrator {
            links,
            gain_per_step,
            q,
            x_prev: x0,
            pose: None,
        })
    }

    /// Joint angles for the next sample `x`. On error the state is unchanged.
    pub fn update(&mut self, x: Vector2<f64>) -> Result<Vector2<f64>, KinematicsError> {
        if !(x[0].is_finite() && x[1].is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        let pose = self.pose()?;
        let error = self.x_prev - pose.position_m;
        let j_inv = pose.jacobian_inverse(&self.links)?;
        let q = self.q + j_inv * ((x - self.x_prev) + self.gain_per_step * error);
        if !(q[0].is_finite() && q[1].is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        self.q = q;
        self.x_prev = x;
        self.pose = None;
        Ok(q)
    }

    /// The loop closed at [`Self::joints`] (nominal links), computed once per update.
    pub fn pose(&mut self) -> Result<Pose, KinematicsError> {
        if let Some(pose) = self.pose {
            return Ok(pose);
        }
        let pose = forward(&self.links, self.q)?;
        self.pose = Some(pose);
        Ok(pose)
    }

    pub fn joints(&self) -> Vector2<f64> {
        self.q
    }

    /// Residual e = x − Φ(q) of the last sample.
    pub fn residual(&self) -> Result<Vector2<f64>, KinematicsError> {
        Ok(self.x_prev - forward(&self.links, self.q)?.position_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_a_moving_point_and_corrects_an_initial_error() {
        let links = Links::PAPER;
        let mut ik = IkIntegrator::new(links, 0.3, Vector2::new(0.015, 0.065)).unwrap();
        // Start 20 µm off: the residual decays by (1 − 0.3) per step.
        ik.q = inverse(&links, Vector2::new(0.01502, 0.065)).unwrap();
        let mut worst_late = 0.0f64;
        for k in 0..20_000 {
            let t = f64::from(k) * 1e-4;
            let x = Vector2::new(
                0.015 + 50e-6 * (3.0 * t).cos(),
                0.065 + 50e-6 * (3.0 * t).sin(),
            );
            let q = ik.update(x).unwrap();
            if k > 100 {
                let p = forward(&links, q).unwrap().position_m;
                worst_late = worst_late.max((p - x).norm());
            }
        }
        assert!(worst_late < 1e-10, "{worst_late:e}");
    }

    #[test]
    fn pose_is_the_loop_closed_at_the_current_joints() {
        let links = Links::PAPER;
        let mut ik = IkIntegrator::new(links, 0.3, Vector2::new(0.015, 0.065)).unwrap();
        for k in 0..5 {
            let x = Vector2::new(0.015 + 1e-6 * f64::from(k), 0.065);
            let q = ik.update(x).unwrap();
            let expect = forward(&links, q).unwrap();
            assert_eq!(ik.pose().unwrap(), expect);
            // Asked twice, the same (cached) pose.
            assert_eq!(ik.pose().unwrap(), expect);
        }
    }

    #[test]
    fn refuses_non_finite_and_unreachable() {
        let mut ik = IkIntegrator::new(Links::PAPER, 0.3, Vector2::new(0.015, 0.065)).unwrap();
        let before = ik.joints();
        assert!(ik.update(Vector2::new(f64::NAN, 0.0)).is_err());
        assert_eq!(ik.joints(), before);
        assert!(IkIntegrator::new(Links::PAPER, 0.3, Vector2::new(0.5, 0.5)).is_err());
    }
}
