//! Requests to the nodes and their replies, the controller's status and every node's stats.
//!
//! Queryables answer postcard by default and JSON with the selector parameter `format=json`;
//! a request payload is read in the same format as the reply. JSON field names are the Rust
//! field names below, enum variants are snake_case.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{Header, Node, Stepping};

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

/// One sample of a timed path (SI units): the reference the controller follows, interpolated
/// between samples by the quintic through both ends' position, velocity and acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct PathPoint {
    pub position_m: [f64; 2],
    pub velocity_m_s: [f64; 2],
    pub acceleration_m_s2: [f64; 2],
    /// Line of the program (G-code or CSV) this sample executes, 1-based; 0: none.
    pub line: u32,
    /// A rapid (G0, an approach): not scored as a feed move.
    pub rapid: bool,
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
    /// Follow the timed path uploaded as `upload` on `panto/<robot>/controller/path` (and
    /// validated there): it starts where the robot is, at rest.
    Path {
        upload: u64,
    },
    /// The moving path decelerates along itself to rest, within the limits, and waits there.
    Pause,
    /// A paused path accelerates back to its feed.
    Resume,
    /// The moving path runs at `share` of its timed feed, in (0, 1], reached by a ramp within
    /// the limits.
    FeedOverride {
        share: f64,
    },
}

/// Points sent per [`PathPart::Points`] by this project's clients: 4096 samples are under
/// 220 KB in postcard, inside [`crate::MAX_REQUEST_BYTES`].
pub const PATH_CHUNK_POINTS: usize = 4096;

/// The most samples a path may have: an hour at 1 kHz.
pub const MAX_PATH_POINTS: usize = 3_600_000;

/// One part of a timed path's upload, in order: `Begin`, then `Points` from offset 0 on, each
/// starting where the last ended, then `End`, which the controller answers once it has checked
/// every sample (off its loop).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PathPart {
    /// A new upload (it replaces one not yet ended): the samples' period and how many come.
    Begin { period_s: f64, points: u32 },
    /// The samples `offset..offset + points.len()`.
    Points { offset: u32, points: Vec<PathPoint> },
    /// Every sample was sent: check the whole path. Accepted, it can be started by
    /// [`TrajectoryCommand::Path`].
    End,
}

/// Query payload on `panto/<robot>/controller/path`, answered with an [`Ack`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PathRequest {
    pub header: Header,
    /// The client's number for this upload (each part names it).
    pub upload: u64,
    pub part: PathPart,
}

/// Query payload on `panto/<robot>/controller/trajectory`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrajectoryRequest {
    pub header: Header,
    pub command: TrajectoryCommand,
}

/// Whether a request was taken; a refusal names the field at fault in `reason`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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

impl ConfigRequest {
    /// A request that changes nothing (every field None): it only reads the configuration.
    pub fn unchanged() -> ConfigRequest {
        ConfigRequest {
            header: Header::new(0, 0),
            measurement: None,
            dob: None,
            kp_per_s2: None,
            kv_per_s: None,
        }
    }
}

/// The controller's configuration after a [`ConfigRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MotionState {
    /// No trajectory: zero current (in lockstep the plant waits).
    Stopped,
    Holding,
    /// A circle or a path is being tracked.
    Moving,
    /// A circle or a path has ended; holding its last point.
    Done,
}

/// Reply of `panto/<robot>/controller/status`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerStatus {
    pub header: Header,
    pub measurement: Measurement,
    pub dob: bool,
    /// Weight of the DOB compensation in [0, 1] (fades in and out).
    pub dob_weight: f64,
    pub motion: MotionState,
    /// Step index at which the current trajectory started.
    pub start_seq: Option<u64>,
    /// Seconds along it (a path's own time, which a pause stops), and its duration.
    pub trajectory_time_s: f64,
    pub trajectory_duration_s: f64,
    /// Where the robot is: the reference now (holding, moving, done), or the PSD's last reading
    /// when stopped; None before any sample. A path starts here.
    pub position_m: Option<[f64; 2]>,
    /// The line of the program (G-code or CSV) being executed, 1-based; 0: none.
    pub line: u32,
    /// The share of its timed feed a path runs at (`FeedOverride`), 1 otherwise.
    pub feed_override: f64,
    /// A path is paused (or decelerating to its pause).
    pub paused: bool,
}

/// Query payload on `panto/<robot>/<node>/reset`: back to step 0 and a fresh state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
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

/// Why a request was refused: the field at fault (`request` when the payload itself is
/// missing or does not decode) and what is wrong with it. Replies carry it as the text
/// `"<field>: <reason>"` in [`Ack::reason`] and [`ConfigReply::reason`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct RequestError {
    pub field: &'static str,
    pub reason: String,
}

impl RequestError {
    pub fn new(field: &'static str, reason: impl Into<String>) -> RequestError {
        RequestError {
            field,
            reason: reason.into(),
        }
    }

    /// The payload is missing or does not decode.
    pub fn request(reason: impl Into<String>) -> RequestError {
        RequestError::new("request", reason)
    }
}

impl Ack {
    /// The reply to a request handled with `outcome`.
    pub fn of(header: Header, outcome: Result<(), RequestError>) -> Ack {
        match outcome {
            Ok(()) => Ack {
                header,
                accepted: true,
                reason: String::new(),
            },
            Err(e) => Ack {
                header,
                accepted: false,
                reason: e.to_string(),
            },
        }
    }
}

/// Reply of `panto/<robot>/<node>/stats`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeStats {
    pub header: Header,
    pub node: Node,
    pub stepping: Stepping,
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
    /// Requests refused as malformed, over every queryable of the node.
    pub bad_requests: u64,
    /// The fault injector's counts, when one runs (fault tests only).
    pub injected: Option<Injected>,
    /// The real-time options the node's process runs with (`[realtime]`, realtime stepping).
    pub realtime: RealtimeApplied,
    /// The node's own counters.
    pub counters: NodeCounters,
}

/// The real-time options a node asked for and what the operating system granted.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RealtimeApplied {
    /// SCHED_FIFO priority of the loop thread; None: the normal scheduler (or SCHED_IDLE).
    pub fifo_priority: Option<u8>,
    /// Every thread at SCHED_IDLE: runs only on a CPU the others leave idle (the observer's
    /// `[realtime] observer_idle`).
    #[serde(default)]
    pub idle: bool,
    /// CPUs the process is pinned to; empty: any.
    pub cpus: Vec<u16>,
    /// Memory locked (mlockall): no page faults in the loop.
    pub memory_locked: bool,
    /// What was asked for and refused, one phrase each (e.g. "SCHED_FIFO 80: EPERM").
    pub refused: Vec<String>,
}

impl RealtimeApplied {
    /// One line for `status`: what runs, and what was refused.
    pub fn describe(&self) -> String {
        let mut parts = vec![match (self.fifo_priority, self.idle) {
            (Some(p), _) => format!("SCHED_FIFO {p}"),
            (None, true) => "SCHED_IDLE".to_string(),
            (None, false) => "normal scheduling".to_string(),
        }];
        if !self.cpus.is_empty() {
            let cpus: Vec<String> = self.cpus.iter().map(u16::to_string).collect();
            parts.push(format!("CPUs {}", cpus.join(",")));
        }
        if self.memory_locked {
            parts.push("memory locked".into());
        }
        if !self.refused.is_empty() {
            parts.push(format!("refused: {}", self.refused.join("; ")));
        }
        parts.join(", ")
    }
}

impl NodeStats {
    /// The plant's counters, when these are a plant's stats.
    pub fn plant(&self) -> Option<&PlantCounters> {
        match &self.counters {
            NodeCounters::Plant(c) => Some(c),
            _ => None,
        }
    }

    /// The observer's counters, when these are an observer's stats.
    pub fn observer(&self) -> Option<&ObserverCounters> {
        match &self.counters {
            NodeCounters::Observer(c) => Some(c),
            _ => None,
        }
    }

    /// The controller's counters, when these are a controller's stats.
    pub fn controller(&self) -> Option<&ControllerCounters> {
        match &self.counters {
            NodeCounters::Controller(c) => Some(c),
            _ => None,
        }
    }
}

/// Samples the fault injector dropped or delayed on the streams a node receives.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Injected {
    pub dropped: u64,
    pub late: u64,
}

/// Each node's own counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum NodeCounters {
    Plant(PlantCounters),
    Observer(ObserverCounters),
    Controller(ControllerCounters),
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PlantCounters {
    /// Steps whose command the amplifier clipped.
    pub saturated_steps: u64,
    /// Commands refused (non-finite, wrong run).
    pub refused_steps: u64,
    /// Steps with zero current: watchdog, step timeout, controller conflict.
    pub braked_steps: u64,
    /// Times the watchdog (or the lockstep step timeout) tripped.
    pub watchdog_trips: u64,
    /// Commands that came after a later one.
    pub commands_late: u64,
    /// Controller processes alive for this robot now.
    pub controllers_alive: u64,
    /// Times a second controller appeared.
    pub controller_conflicts: u64,
    /// Why and at which step the plant last cut the torque on its own (None: never).
    pub last_brake: Option<Brake>,
}

/// The plant cut the torque on its own at `step`, for `reason`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Brake {
    pub step: u64,
    pub reason: BrakeReason,
}

/// Why the plant cut the torque on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BrakeReason {
    /// Realtime: no fresh command for `plant.watchdog_periods`.
    Watchdog,
    /// Lockstep: no command for `plant.step_timeout_s` while moving, no controller alive.
    ControllerGone,
    /// Lockstep: no command for `plant.step_timeout_s` while moving, though a controller's
    /// liveliness token is up (hung, stopped, or starved of estimates).
    ControllerSilent,
    /// More than one controller alive: following neither.
    ControllerConflict,
    /// The e-stop input was pressed (latched until a reset).
    EStop,
    /// The drive reported a fault (until a reset brings it up again).
    DriveFault,
}

impl BrakeReason {
    /// One phrase for `status` and logs.
    pub fn describe(self) -> &'static str {
        match self {
            BrakeReason::Watchdog => "no fresh command within the watchdog (realtime)",
            BrakeReason::ControllerGone => {
                "no command within the step timeout while moving, and no controller alive"
            }
            BrakeReason::ControllerSilent => {
                "the controller is alive but sent no command within the step timeout while moving (hung or stopped?)"
            }
            BrakeReason::ControllerConflict => "two controllers alive",
            BrakeReason::EStop => "the e-stop was pressed",
            BrakeReason::DriveFault => "the drive reported a fault",
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ObserverCounters {
    /// Sensor samples not stepped (a later one was newer).
    pub skipped: u64,
    /// Sensor samples refused (non-finite, out of range).
    pub rejected: u64,
    pub resets: u64,
    pub sensors_lost: u64,
    pub sensors_late: u64,
    /// Samples that marked their PSD or encoder reading invalid (the last valid one was used).
    pub invalid_readings: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerCounters {
    /// Steps whose command hit the current limit.
    pub saturated: u64,
    /// Steps that gave a zero command on a fault (non-finite state).
    pub faults: u64,
    /// Steps with an estimate of the wanted age, with an older one, without one.
    pub estimates_fresh: u64,
    pub estimates_stale: u64,
    pub estimates_missing: u64,
    /// Age of the estimate a command used, µs.
    pub estimate_age_p50_us: u64,
    pub estimate_age_p99_us: u64,
    pub estimate_age_max_us: u64,
    pub sensors_lost: u64,
    pub sensors_late: u64,
    pub estimates_lost: u64,
    pub estimates_late: u64,
    /// Times the plant restarted under the controller (a new run it had not reset).
    pub plant_restarts: u64,
    /// Controller events the bus did not take.
    pub events_not_announced: u64,
    /// Samples that marked their PSD or encoder reading invalid (the last valid one was used).
    pub invalid_readings: u64,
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
    /// Samples `offset..` of the checked path `upload` (of `total` samples every `period_s`),
    /// published in parts as it starts, before the `Trajectory` change that starts it: what a
    /// recording needs to follow, replay and draw it.
    PathSamples {
        upload: u64,
        period_s: f64,
        total: u32,
        offset: u32,
        points: Vec<PathPoint>,
    },
    /// The feed of the moving path after an accepted pause, resume or override.
    Feed(FeedState),
}

/// A path's feed: its own time τ from trajectory time `t0_s` on, the rate ramped from `from`
/// to `to` over `ramp_s` by the quintic smootherstep (τ = `tau0_s` at `t0_s`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FeedState {
    pub t0_s: f64,
    pub tau0_s: f64,
    pub from: f64,
    pub to: f64,
    pub ramp_s: f64,
    /// The override, in (0, 1].
    pub share: f64,
    pub paused: bool,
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
    fn counters_are_read_by_node() {
        let stats = NodeStats {
            header: Header::new(0, 0),
            node: Node::Plant,
            stepping: Stepping::Lockstep,
            uptime_s: 1.0,
            steps: 10,
            step_rate_hz: 10.0,
            decode_errors: 0,
            stale_samples: 0,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            bad_requests: 0,
            injected: None,
            realtime: RealtimeApplied::default(),
            counters: NodeCounters::Plant(PlantCounters {
                watchdog_trips: 3,
                braked_steps: 7,
                ..Default::default()
            }),
        };
        assert_eq!(stats.plant().map(|c| c.braked_steps), Some(7));
        assert_eq!(stats.plant().map(|c| c.watchdog_trips), Some(3));
        assert_eq!(stats.controller(), None);
        assert_eq!(stats.observer(), None);
    }
}
