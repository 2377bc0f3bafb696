//! What the controller's requests do, without the bus: each handler validates the whole
//! request before it changes anything, and a refusal names the field at fault. The node
//! decodes the request and replies; the property tests drive these with any input.

use std::sync::Arc;

use panto_path::TimedPath;
use panto_protocol::{
    ConfigRequest, ControllerChange, MotionState, RequestError, TrajectoryCommand,
    TrajectoryRequest,
};

use crate::upload::Uploads;
use crate::{Controller, FeedChange, GainError, Mode, Trajectory};

/// How far from where the robot is a path may start: ten quanta of the PSD (a stopped
/// robot is where its last reading says, within the noise).
pub const PATH_START_TOLERANCE_M: f64 = 10e-6;

/// The `Fresh` event a new controller announces: its mode, gains, rate, estimate delay,
/// stepping and whole configuration (`config_toml`), which is what replay starts from.
pub fn fresh_change(
    controller: &Controller,
    lockstep: bool,
    config_toml: String,
) -> ControllerChange {
    let mode = controller.mode();
    let control = controller.control();
    ControllerChange::Fresh {
        measurement: mode.measurement,
        dob: mode.dob,
        kp_per_s2: control.kp_per_s2,
        kv_per_s: control.kv_per_s,
        rate_hz: control.rate_hz,
        estimate_delay_steps: control.estimate_delay_steps,
        lockstep,
        config_toml,
    }
}

/// Starts, holds or stops; a refused trajectory changes nothing. A path is one of `uploads`,
/// started at step `seq` from where the robot is (`measured`: the PSD's last reading, for a
/// stopped controller).
pub fn apply_trajectory(
    controller: &mut Controller,
    r: &TrajectoryRequest,
    uploads: &Uploads,
    measured: Option<[f64; 2]>,
    seq: u64,
) -> Result<(), RequestError> {
    let refused = |e: crate::TrajectoryError| RequestError::new(e.field, e.reason);
    match r.command {
        TrajectoryCommand::Path { upload } => {
            start_path(controller, uploads.ready(upload)?, measured, seq)
        }
        TrajectoryCommand::Pause => controller
            .change_feed(seq, FeedChange::Pause)
            .map_err(refused),
        TrajectoryCommand::Resume => controller
            .change_feed(seq, FeedChange::Resume)
            .map_err(refused),
        TrajectoryCommand::FeedOverride { share } => controller
            .change_feed(seq, FeedChange::Override(share))
            .map_err(refused),
        TrajectoryCommand::Circle(c) => controller
            .set_trajectory(Trajectory::Circle(c.into()))
            .map_err(refused),
        TrajectoryCommand::Hold { position_m } => controller
            .set_trajectory(Trajectory::Hold { position_m })
            .map_err(refused),
        TrajectoryCommand::Stop => {
            controller.stop();
            Ok(())
        }
    }
}

/// Starts a checked path (see [`crate::upload`]) at step `seq`: only from rest (not while a
/// circle or path moves) and where the robot is, within [`PATH_START_TOLERANCE_M`].
pub fn start_path(
    controller: &mut Controller,
    path: Arc<TimedPath>,
    measured: Option<[f64; 2]>,
    seq: u64,
) -> Result<(), RequestError> {
    if controller.motion_state(seq) == MotionState::Moving {
        return Err(RequestError::new(
            "command",
            "the robot is moving: a path starts at rest (wait for the end, or stop first)",
        ));
    }
    let at = controller.position_m(seq).or(measured).ok_or_else(|| {
        RequestError::new(
            "command",
            "no sample received yet: where the robot is is not known",
        )
    })?;
    let start = path.points.first().map(|p| p.position_m).unwrap_or(at);
    let off = ((start[0] - at[0]).powi(2) + (start[1] - at[1]).powi(2)).sqrt();
    if off.is_nan() || off > PATH_START_TOLERANCE_M {
        return Err(RequestError::new(
            "upload",
            format!(
                "the path starts at {:.4},{:.4} mm, {:.1} µm from the robot at {:.4},{:.4} mm: \
                 time it from where the robot is (`status` says)",
                start[0] * 1e3,
                start[1] * 1e3,
                off * 1e6,
                at[0] * 1e3,
                at[1] * 1e3
            ),
        ));
    }
    controller.start_checked(Trajectory::Path(path));
    Ok(())
}

/// Measurement, DOB and gains, all or nothing: a trial copy takes every change first.
pub fn apply_config(controller: &mut Controller, r: &ConfigRequest) -> Result<(), RequestError> {
    let current = controller.mode();
    let mode = Mode {
        measurement: r.measurement.unwrap_or(current.measurement),
        dob: r.dob.unwrap_or(current.dob),
    };
    let kp = r.kp_per_s2.unwrap_or(controller.control().kp_per_s2);
    let kv = r.kv_per_s.unwrap_or(controller.control().kv_per_s);
    let mut trial = controller.clone();
    trial
        .set_mode(mode)
        .map_err(|e| RequestError::new("dob", e.to_string()))?;
    trial.set_gains(kp, kv).map_err(|e| match e {
        GainError::Invalid { field, value } => RequestError::new(
            field,
            format!(
                "must be finite and {}, got {value}",
                if field == "kp_per_s2" { "> 0" } else { ">= 0" }
            ),
        ),
        GainError::Unstable(s) => RequestError::new("kp_per_s2, kv_per_s", s.to_string()),
    })?;
    *controller = trial;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_model::Config;
    use panto_protocol::{decode, CircleParams, Header, Measurement, Sensors};
    use proptest::prelude::*;

    fn controller() -> Controller {
        let config = Config::default_config().unwrap();
        Controller::from_config(&config, crate::Case::TaskDob.mode()).unwrap()
    }

    fn sensors(seq: u64) -> Sensors {
        let config = Config::default_config().unwrap();
        let mut plant =
            panto_plant_sim::Plant::from_config(&config, config.trajectory.center_m, 1).unwrap();
        let mut s = plant.sensors();
        s.header.seq = seq;
        plant.brake();
        s
    }

    /// Any f64, with the special values drawn often.
    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(0.0),
            Just(-0.0),
            Just(f64::MAX),
            Just(f64::MIN_POSITIVE),
            -1.0..1.0f64,
            -1e3..1e3f64,
            any::<f64>(),
        ]
    }

    fn any_circle() -> impl Strategy<Value = CircleParams> {
        (
            any_f64(),
            0.0..0.12f64,
            any_f64(),
            any_f64(),
            any_f64(),
            any_f64(),
        )
            .prop_map(|(x, y, radius_m, period_s, turns, ramp_s)| CircleParams {
                center_m: [x.clamp(-0.05, 0.08), y],
                radius_m: radius_m.abs().min(0.02),
                period_s,
                turns,
                ramp_s,
            })
    }

    fn checked(from: [f64; 2], to: [f64; 2]) -> Arc<TimedPath> {
        let config = Config::default_config().unwrap();
        let timed = panto_path::time(
            &panto_path::Robot::from_config(&config),
            &panto_path::shapes::point_to_point(to.into()),
            from.into(),
        )
        .unwrap();
        Arc::new(timed)
    }

    #[test]
    fn a_path_starts_only_at_rest_where_the_robot_is() {
        let at = [0.015, 0.065];
        let path = checked(at, [0.016, 0.065]);
        let mut ctl = controller();
        let unknown = start_path(&mut ctl, Arc::clone(&path), None, 0).unwrap_err();
        assert_eq!(unknown.field, "command", "{unknown}");
        // Stopped: where the PSD says, within the tolerance.
        let off = [at[0] + 2.0 * PATH_START_TOLERANCE_M, at[1]];
        let far = start_path(&mut ctl, Arc::clone(&path), Some(off), 0).unwrap_err();
        assert_eq!(far.field, "upload", "{far}");
        assert!(far.reason.contains("20.0 µm from the robot"), "{far}");
        assert_eq!(ctl.trajectory(), None);
        let near = [at[0] + 0.5 * PATH_START_TOLERANCE_M, at[1]];
        start_path(&mut ctl, Arc::clone(&path), Some(near), 0).unwrap();
        assert_eq!(ctl.motion_state(0), MotionState::Moving);
        assert_eq!(ctl.position_m(0), Some(at));
        // Moving: refused, whatever its start.
        let again = start_path(&mut ctl, Arc::clone(&path), Some(at), 0).unwrap_err();
        assert_eq!(again.field, "command", "{again}");
        // Holding: where the hold is, not where the PSD says.
        let mut holding = controller();
        holding
            .set_trajectory(Trajectory::Hold {
                position_m: [0.016, 0.065],
            })
            .unwrap();
        let back = checked([0.016, 0.065], at);
        assert!(start_path(&mut holding, Arc::clone(&back), Some(at), 0).is_ok());
        let mut holding = controller();
        holding
            .set_trajectory(Trajectory::Hold { position_m: at })
            .unwrap();
        assert_eq!(
            start_path(&mut holding, back, Some([0.016, 0.065]), 0)
                .unwrap_err()
                .field,
            "upload"
        );
    }

    #[test]
    fn a_path_request_names_an_upload_that_was_checked() {
        let mut ctl = controller();
        let r = TrajectoryRequest {
            header: Header::new(0, 0),
            command: TrajectoryCommand::Path { upload: 9 },
        };
        let refused = apply_trajectory(&mut ctl, &r, &Uploads::default(), Some([0.015, 0.065]), 0)
            .unwrap_err();
        assert_eq!(refused.field, "upload", "{refused}");
        assert_eq!(ctl.trajectory(), None);
    }

    /// Found by the property test below: a gain of 1e300 once made the eigenvalue search
    /// spin forever inside the request handler.
    #[test]
    fn absurd_gains_are_refused_at_once() {
        let mut ctl = controller();
        for kp in [1e300, f64::MAX, 1e30] {
            let r = ConfigRequest {
                header: Header::new(0, 0),
                measurement: None,
                dob: None,
                kp_per_s2: Some(kp),
                kv_per_s: None,
            };
            let refused = apply_config(&mut ctl, &r).unwrap_err();
            assert_eq!(refused.field, "kp_per_s2, kv_per_s", "{refused}");
            assert!(
                refused.to_string().starts_with("kp_per_s2, kv_per_s: "),
                "{refused}"
            );
        }
    }

    proptest! {
        // A fixed seed: the suite is deterministic; change it to explore further.
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0005),
            ..ProptestConfig::with_cases(3000)
        })]

        /// Whatever the circle, the handler does not panic; an accepted one gives finite
        /// references and finite, limited currents; a refused one changes nothing.
        #[test]
        fn any_circle_is_refused_or_safe(c in any_circle()) {
            let mut ctl = controller();
            let before = ctl.trajectory();
            let r = TrajectoryRequest { header: Header::new(0, 0), command: TrajectoryCommand::Circle(c) };
            match apply_trajectory(&mut ctl, &r, &Uploads::default(), None, 0) {
                Ok(()) => {
                    let t = ctl.trajectory().unwrap();
                    for i in 0..=16 {
                        let at = t.duration_s() * f64::from(i) / 16.0;
                        let reference = t.sample(at);
                        prop_assert!(reference.position_m.iter().chain(&reference.velocity_m_s)
                            .chain(&reference.acceleration_m_s2).all(|v| v.is_finite()), "{c:?} at {at}");
                    }
                    let command = ctl.step(&sensors(0), None);
                    let limit = Config::default_config().unwrap().robot.current_limit_a;
                    prop_assert!(command.current_a.iter().all(|i| i.is_finite() && i.abs() <= limit));
                }
                Err(refused) => {
                    prop_assert!(ctl.trajectory() == before, "{refused}");
                    prop_assert!(["center_m", "radius_m", "period_s", "turns", "ramp_s"].contains(&refused.field), "{refused}");
                }
            }
        }

        /// Any gains and mode: accepted ones pass the stability check, refused ones change
        /// nothing and name the field.
        #[test]
        fn any_config_is_refused_or_stable(kp in proptest::option::of(any_f64()),
                                           kv in proptest::option::of(any_f64()),
                                           dob in proptest::option::of(any::<bool>()),
                                           joint in any::<bool>()) {
            let mut ctl = controller();
            let (mode, control) = (ctl.mode(), *ctl.control());
            let r = ConfigRequest {
                header: Header::new(0, 0),
                measurement: Some(if joint { Measurement::Joint } else { Measurement::Task }),
                dob,
                kp_per_s2: kp,
                kv_per_s: kv,
            };
            match apply_config(&mut ctl, &r) {
                Ok(()) => {
                    let c = ctl.control();
                    prop_assert!(c.kp_per_s2.is_finite() && c.kp_per_s2 > 0.0);
                    prop_assert!(c.kv_per_s.is_finite() && c.kv_per_s >= 0.0);
                    if ctl.mode().dob {
                        prop_assert!(crate::stability::check(c).is_ok());
                    }
                }
                Err(refused) => {
                    prop_assert_eq!(ctl.mode(), mode);
                    prop_assert_eq!(ctl.control(), &control);
                    prop_assert!(["kp_per_s2", "kv_per_s", "kp_per_s2, kv_per_s", "dob"].contains(&refused.field), "{refused}");
                }
            }
        }

        /// Bytes off the network: whatever decodes is handled like any request, the rest is
        /// refused by the decoder; nothing panics.
        #[test]
        fn any_bytes_to_every_handler(bytes in proptest::collection::vec(any::<u8>(), 0..96)) {
            let mut ctl = controller();
            if let Ok(r) = decode::<TrajectoryRequest>(&bytes) {
                let _ = apply_trajectory(&mut ctl, &r, &Uploads::default(), None, 0);
            }
            if let Ok(r) = decode::<ConfigRequest>(&bytes) {
                let _ = apply_config(&mut ctl, &r);
            }
            if let Ok(r) = decode::<panto_protocol::PathRequest>(&bytes) {
                let _ = Uploads::default().receive(r);
            }
            let _ = ctl.step(&sensors(1), None);
        }
    }
}
