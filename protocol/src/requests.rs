//! Requests to the nodes and their replies, the controller's status and every node's stats.
//!
//! Queryables answer postcard by default and JSON with the selector parameter `format=json`;
//! a request payload is read in the same format as the reply. JSON field names are the Rust
//! field names below, enum variants are snake_case.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::Header;

/// Where the controller measures the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Measurement {
    /// Motor encoders, mapped through the nominal kinematics.
    Joint,
    /// The PSD on the end effector.
    Task,
}

/// A circle in task space (SI units), as on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CircleParams {
    pub center_m: [f64; 2],
    pub radius_m: f64,
    pub period_s: f64,
    pub turns: f64,
    pub ramp_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryCommand {
    Circle(CircleParams),
    Hold {
        position_m: [f64; 2],
    },
    /// Zero current from the next step on.
    Stop,
}

/// Query payload on `panto/<robot>/controller/trajectory`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRequest {
    pub header: Header,
    pub command: TrajectoryCommand,
}

/// Whether a request was taken; a refusal names the field at fault in `reason`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    pub header: Header,
    pub accepted: bool,
    pub reason: String,
}

/// Query payload on `panto/<robot>/controller/config`; absent fields are left as they are.
/// An empty request (every field `None`) only reads the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ConfigRequest {
    pub header: Header,
    pub measurement: Option<Measurement>,
    pub dob: Option<bool>,
    pub kp_per_s2: Option<f64>,
    pub kv_per_s: Option<f64>,
}

/// The controller's configuration after a [`ConfigRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigReply {
    pub header: Header,
    pub accepted: bool,
    pub reason: String,
    pub measurement: Measurement,
    pub dob: bool,
    pub kp_per_s2: f64,
    pub kv_per_s: f64,
    pub rate_hz: f64,
    pub estimate_delay_steps: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionState {
    /// No trajectory: zero current (in lockstep the plant waits).
    Stopped,
    Holding,
    /// A circle is being tracked.
    Moving,
    /// A circle has ended; holding its last point.
    Done,
}

/// Reply of `panto/<robot>/controller/status`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerStatus {
    pub header: Header,
    pub measurement: Measurement,
    pub dob: bool,
    /// Weight of the DOB compensation in [0, 1] (fades in and out).
    pub dob_weight: f64,
    pub motion: MotionState,
    /// Step index at which the current trajectory started.
    pub start_seq: Option<u64>,
    /// Seconds since it started, and its duration.
    pub trajectory_time_s: f64,
    pub trajectory_duration_s: f64,
}

/// Query payload on `panto/<robot>/<node>/reset`: back to step 0 and a fresh state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResetRequest {
    /// `header.epoch` is the new run: the plant stamps it on every sample from now on, and the
    /// controller and observer take only samples of it.
    pub header: Header,
    /// Seed of the plant's sensor noise.
    pub seed: u64,
    /// Where the plant's end effector starts (at rest); None: where the configuration says.
    pub position_m: Option<[f64; 2]>,
    /// Controller mode after the reset; None: unchanged.
    pub measurement: Option<Measurement>,
    pub dob: Option<bool>,
}

/// Reply of `panto/<robot>/<node>/stats`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStats {
    pub header: Header,
    pub node: String,
    /// `lockstep` or `realtime`.
    pub stepping: String,
    pub uptime_s: f64,
    pub steps: u64,
    /// Steps per second over the last second.
    pub step_rate_hz: f64,
    /// Samples that failed to decode (dropped).
    pub decode_errors: u64,
    /// Samples dropped as stale or out of order.
    pub stale_samples: u64,
    /// Realtime deadlines missed.
    pub overruns: u64,
    /// Node-specific latency (plant: Sensors(k) published → Command(k) received), µs.
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    /// Other counters, by name.
    pub counters: Vec<(String, u64)>,
}

impl NodeStats {
    /// The counter called `name`, if the node reports it.
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
    }
}

/// What changed in the controller, as [`ControllerEvent::change`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControllerChange {
    /// A fresh controller (start, reset, plant restart): stopped, in this mode, with these gains.
    Fresh {
        measurement: Measurement,
        dob: bool,
        kp_per_s2: f64,
        kv_per_s: f64,
        rate_hz: f64,
        estimate_delay_steps: u32,
        lockstep: bool,
        /// The configuration file the controller runs with (TOML), for replay.
        config_toml: String,
    },
    /// An accepted trajectory request.
    Trajectory(TrajectoryCommand),
    /// An accepted configuration request (as it was sent).
    Config(ConfigRequest),
}

/// Published on `panto/<robot>/controller/event` for each change of the controller's state,
/// stamped with the first step it applies to (`header.seq`, `header.epoch`): with the Sensors
/// and Estimates, enough to replay a recording in-process bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerEvent {
    pub header: Header,
    pub change: ControllerChange,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_are_found_by_name() {
        let stats = NodeStats {
            header: Header::new(0, 0),
            node: "plant".into(),
            stepping: "lockstep".into(),
            uptime_s: 1.0,
            steps: 10,
            step_rate_hz: 10.0,
            decode_errors: 0,
            stale_samples: 0,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            counters: vec![("watchdog_trips".into(), 3), ("braked_steps".into(), 7)],
        };
        assert_eq!(stats.counter("braked_steps"), Some(7));
        assert_eq!(stats.counter("watchdog_trips"), Some(3));
        assert_eq!(stats.counter("nonexistent"), None);
    }
}
