//! The sensor model beside its parameters ([`SensorParams`]): what the incremental encoders and
//! the PSD report for a state, and what a reading says back. The plant samples with the first
//! pair, the observer and the controller read with the second; a drive of a real robot (or a
//! node written in another language) uses the same conversions.
//!
//! - Encoders: a count is the motor angle `n·q` over one count's angle, rounded down, plus the
//!   homing offset; read back as the middle of that count's interval.
//! - PSD: the end-effector position, noise added, over the quantisation step, rounded to the
//!   nearest count; read back as the count times the step.

use nalgebra::Vector2;

use crate::params::SensorParams;

/// Encoder counts at joint angles `q` (rad) through a gear of `gear_ratio`.
#[inline(always)]
pub fn encoder_counts(sensor: &SensorParams, gear_ratio: f64, q: Vector2<f64>) -> [i64; 2] {
    let per_count = sensor.rad_per_count();
    let offset = sensor.encoder_homing_offset_counts;
    [0, 1].map(|i| (gear_ratio * q[i] / per_count).floor() as i64 + offset[i])
}

/// Joint angles from encoder counts: the middle of the count's interval, homing offset removed.
#[inline(always)]
pub fn encoder_angles(sensor: &SensorParams, gear_ratio: f64, counts: [i64; 2]) -> Vector2<f64> {
    let per_count = sensor.rad_per_count();
    let offset = sensor.encoder_homing_offset_counts;
    Vector2::new(
        ((counts[0] - offset[0]) as f64 + 0.5) * per_count / gear_ratio,
        ((counts[1] - offset[1]) as f64 + 0.5) * per_count / gear_ratio,
    )
}

/// PSD counts of the end effector at `position_m` with the reading's noise `noise_m` (zero for
/// a noiseless sensor).
#[inline(always)]
pub fn psd_counts(sensor: &SensorParams, position_m: Vector2<f64>, noise_m: [f64; 2]) -> [i64; 2] {
    let res = sensor.psd_resolution_m;
    [0, 1].map(|i| ((position_m[i] + noise_m[i]) / res).round() as i64)
}

/// End-effector position from a PSD reading.
#[inline(always)]
pub fn psd_position(sensor: &SensorParams, counts: [i64; 2]) -> Vector2<f64> {
    Vector2::new(counts[0] as f64, counts[1] as f64) * sensor.psd_resolution_m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Config;

    #[test]
    fn a_reading_reads_back_within_one_quantum() {
        let config = Config::default_config().unwrap();
        let (sensor, n) = (config.sensors, config.robot.gear_ratio);
        for q in [
            Vector2::new(0.3, 2.4),
            Vector2::new(-0.01, 1e-7),
            Vector2::zeros(),
        ] {
            let back = encoder_angles(&sensor, n, encoder_counts(&sensor, n, q));
            let quantum = sensor.rad_per_count() / n;
            assert!((back - q).amax() <= quantum / 2.0 + 1e-15, "{q} → {back}");
        }
        let x = Vector2::new(0.015_000_4, 0.064_999_6);
        let back = psd_position(&sensor, psd_counts(&sensor, x, [0.0, 0.0]));
        assert!(
            (back - x).amax() <= sensor.psd_resolution_m / 2.0,
            "{x} → {back}"
        );
        let noisy = psd_counts(&sensor, x, [3e-6, -3e-6]);
        assert_eq!(
            noisy,
            psd_counts(&sensor, x + Vector2::new(3e-6, -3e-6), [0.0, 0.0])
        );
    }
}
