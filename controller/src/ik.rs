//! The feedback-stabilised inverse-kinematics integrator (paper eq. 14–17, docs/control.md §6).
//!
//! q_k = q_{k−1} + J⁻¹(q_{k−1})·[(x_k − x_{k−1}) + k·Ts·e_{k−1}],  e = x − Φ(q),
//! i.e. q̇ = J⁻¹(ẋ + k·e) with the finite difference of x as feed-forward. The error obeys
//! e_k = (1 − k·Ts)·e_{k−1} to first order, so it cannot grow with time as a plain integration
//! of ẋ = J q̇ would. Fed with the reference it gives q_d; fed with the PSD reading it gives the
//! equivalent joint position q_x, in which the kinematic error cancels (eq. 18).

use nalgebra::Vector2;
use panto_model::kinematics::{forward, inverse, CarriedPose, KinematicsError, Pose};
use panto_model::Links;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkIntegrator {
    links: Links,
    gain_per_step: f64,
    q: Vector2<f64>,
    x_prev: Vector2<f64>,
    /// Closes the loop at each update's `q` from the last one's unit vectors, once per `q`:
    /// the controller's pose this step is the next update's starting point.
    carried: CarriedPose,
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
            carried: CarriedPose::default(),
        })
    }

    /// Joint angles for the next sample `x`. On error the state is unchanged. Always inlined,
    /// as [`Self::pose`]: into the controller's [`panto_model::isa::Isa`] copy.
    #[inline(always)]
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
        Ok(q)
    }

    /// The loop closed at [`Self::joints`] (nominal links), computed once per update by a
    /// [`CarriedPose`] (equal to `forward` to rounding).
    #[inline(always)]
    pub fn pose(&mut self) -> Result<Pose, KinematicsError> {
        self.carried.at(&self.links, self.q)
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
        let mut worst = [0.0f64; 2];
        for k in 0..1_000 {
            let t = f64::from(k) * 1e-4;
            let x = Vector2::new(
                0.015 + 50e-6 * (30.0 * t).cos(),
                0.065 + 50e-6 * (30.0 * t).sin(),
            );
            let q = ik.update(x).unwrap();
            let expect = forward(&links, q).unwrap();
            let pose = ik.pose().unwrap();
            // Asked twice, the same (cached) pose.
            assert_eq!(ik.pose().unwrap(), pose);
            assert_eq!(pose.q, q);
            let units = [
                (pose.e_q1 - expect.e_q1).amax(),
                (pose.e_q4 - expect.e_q4).amax(),
                (pose.e_theta2 - expect.e_theta2).amax(),
                (pose.e_theta3 - expect.e_theta3).amax(),
            ];
            worst[0] = units.into_iter().fold(worst[0], f64::max);
            worst[1] = worst[1].max((pose.position_m - expect.position_m).amax());
        }
        // What the carried unit vectors gather between two fresh starts (about 2e-15 here, a
        // random walk of a rounding per update) stays within a few dozen units in the last place.
        // CarriedPose's own test checks the fresh starts.
        assert!(worst[0] < 5e-15 && worst[1] < 2e-16, "{worst:?}");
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
