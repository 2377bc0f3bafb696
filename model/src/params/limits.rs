//! `[limits]`: what any path may ask of the robot.

use serde::{Deserialize, Serialize};

use super::{invalid, non_negative, positive, ConfigError};

/// What any path may ask of the robot (`[limits]`): the timing of every path keeps within these
/// and a path that cannot is refused before anything moves. Left out of older files: the
/// defaults below.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitParams {
    /// End-effector speed |ṗ| (default 20 mm/s). Paths are timed at 90 % of it and of the
    /// joint speed limit: the rest is left to the feedback.
    pub speed_m_s: f64,
    /// End-effector acceleration |p̈| (default 0.1 m/s²: the shipped robot then tracks any
    /// path within about a micrometre under the task-space DOB).
    pub acceleration_m_s2: f64,
    /// End-effector jerk along the path (default 10 m/s³).
    pub jerk_m_s3: f64,
    /// Speed of each actuated joint |q̇ᵢ| (default 5 rad/s).
    pub joint_speed_rad_s: f64,
    /// Share of the amplifier's current limit the feedforward of a path may take for itself;
    /// the rest is left to the feedback and the disturbance compensation (default 0.5).
    pub feedforward_current_share: f64,
    /// Corner blending tolerance of polylines and G-code contours (G64 P overrides it per
    /// program; default 0.2 mm).
    pub blend_tolerance_m: f64,
}

impl Default for LimitParams {
    fn default() -> Self {
        LimitParams {
            speed_m_s: 0.02,
            acceleration_m_s2: 0.1,
            jerk_m_s3: 10.0,
            joint_speed_rad_s: 5.0,
            feedforward_current_share: 0.5,
            blend_tolerance_m: 0.2e-3,
        }
    }
}

impl LimitParams {
    /// Checks every value, naming the field at fault.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let l = self;
        positive("limits.speed_m_s", l.speed_m_s)?;
        positive("limits.acceleration_m_s2", l.acceleration_m_s2)?;
        positive("limits.jerk_m_s3", l.jerk_m_s3)?;
        positive("limits.joint_speed_rad_s", l.joint_speed_rad_s)?;
        positive(
            "limits.feedforward_current_share",
            l.feedforward_current_share,
        )?;
        if l.feedforward_current_share > 1.0 {
            return Err(invalid(
                "limits.feedforward_current_share",
                format!(
                    "is a share of the current limit, in (0, 1], got {}",
                    l.feedforward_current_share
                ),
            ));
        }
        non_negative("limits.blend_tolerance_m", l.blend_tolerance_m)?;
        Ok(())
    }
}
