//! Messages exchanged between the plant simulator, the controller and the observer, and their
//! one codec.
//!
//! # Layout
//! - message types: [`Header`], [`Sensors`], [`Truth`], [`Command`], [`Estimate`];
//! - [`encode`] / [`decode`]: postcard, the only codec entry points; decode rejects trailing
//!   bytes and any version other than [`PROTOCOL_VERSION`];
//! - [`keys`]: key expressions as functions of the robot id (and of the host, for the agents);
//! - [`agent`]: the host agents' requests and replies;
//! - [`admission`]: which queries may act (their own key, a bounded request), before decoding;
//! - [`StreamOrder`]: which received samples are next, repeated or late;
//! - [`wire`]: an encoding field by field; [`golden`]: an example of every message, as
//!   `docs/protocol.md` shows it.
//!
//! Field and variant order is the wire format: append only (golden byte tests pin it).
//! Vectors are `[f64; 2]` in SI units, joint order (q1, q4) and task order (x, y).

use schemars::JsonSchema;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

pub mod admission;
pub mod agent;
pub mod golden;
pub mod keys;
pub mod node;
pub mod order;
pub mod requests;
pub mod wire;

pub use admission::{admit_command, Refusal, MAX_REQUEST_BYTES};
pub use agent::{
    AgentLaunch, AgentReply, AgentStatus, AgentStop, BundleFile, LogsReply, LogsRequest, NodeRun,
    RunState,
};
pub use node::{Node, Stepping};
pub use order::{Arrival, Run, Runs, StreamOrder};
pub use requests::*;

/// Version stamped on every message; decode refuses any other.
pub const PROTOCOL_VERSION: u16 = 7;

/// Carried first by every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    pub version: u16,
    /// The run the sample belongs to: set by a reset, so that samples of an earlier run still
    /// in flight are never taken for the new one (step indices restart at 0).
    pub epoch: u32,
    /// The plant's step index k; replies echo the k they answer.
    pub seq: u64,
    /// Time of the sample: simulated time in lockstep, wall-clock in realtime (ns).
    pub stamp_ns: u64,
}

impl Header {
    pub fn new(seq: u64, stamp_ns: u64) -> Self {
        Header {
            version: PROTOCOL_VERSION,
            epoch: 0,
            seq,
            stamp_ns,
        }
    }

    /// The same header in run `epoch`.
    pub fn in_epoch(self, epoch: u32) -> Self {
        Header { epoch, ..self }
    }
}

/// Bits of [`Sensors::flags`].
pub mod sensor_flags {
    /// The plant applied zero torque because no fresh command came in time.
    pub const WATCHDOG_BRAKE: u32 = 1 << 0;
    /// The amplifier clipped the last command to its current limit.
    pub const CURRENT_SATURATED: u32 = 1 << 1;
    /// The plant refused a step (non-finite or unreachable state) and braked.
    pub const STEP_REFUSED: u32 = 1 << 2;
    /// More than one controller is alive for this robot: the plant follows neither and brakes.
    pub const CONTROLLER_CONFLICT: u32 = 1 << 3;
    /// The PSD said its reading is not valid (no light spot, saturated): `psd_counts` repeat the
    /// last valid reading and must not be taken as a new measurement.
    pub const PSD_INVALID: u32 = 1 << 4;
    /// The encoders said their counts are not valid (a lost index, a count error).
    pub const ENCODER_INVALID: u32 = 1 << 5;
    /// The e-stop is pressed, or was and the plant has not been reset since: zero torque,
    /// whatever the commands say.
    pub const ESTOP: u32 = 1 << 6;
    /// The drive reported a fault: zero torque until a reset brings it up again.
    pub const DRIVE_FAULT: u32 = 1 << 7;
}

/// The last valid reading of each sensor: what a consumer of Sensors measures with when a
/// sample says its PSD or its encoders are not valid ([`sensor_flags::PSD_INVALID`],
/// [`sensor_flags::ENCODER_INVALID`]), so that an invalid reading is never taken as a new
/// measurement. Before the first valid reading, the invalid one is all there is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LastValid {
    encoder_counts: Option<[i64; 2]>,
    psd_counts: Option<[i64; 2]>,
    /// Samples that marked a reading invalid.
    pub invalid: u64,
}

impl LastValid {
    /// Forgets the readings held (a new run), keeping the count.
    pub fn forget(&mut self) {
        self.encoder_counts = None;
        self.psd_counts = None;
    }

    /// The encoder and PSD counts to measure `sensors` with.
    #[inline(always)]
    pub fn counts(&mut self, sensors: &Sensors) -> ([i64; 2], [i64; 2]) {
        let invalid = sensors.flags & (sensor_flags::PSD_INVALID | sensor_flags::ENCODER_INVALID);
        if invalid == 0 {
            self.encoder_counts = Some(sensors.encoder_counts);
            self.psd_counts = Some(sensors.psd_counts);
            return (sensors.encoder_counts, sensors.psd_counts);
        }
        self.invalid += 1;
        let pick = |flag: u32, held: &mut Option<[i64; 2]>, now: [i64; 2]| {
            if invalid & flag == 0 {
                *held = Some(now);
            }
            match (invalid & flag, *held) {
                (0, _) | (_, None) => now,
                (_, Some(kept)) => kept,
            }
        };
        (
            pick(
                sensor_flags::ENCODER_INVALID,
                &mut self.encoder_counts,
                sensors.encoder_counts,
            ),
            pick(
                sensor_flags::PSD_INVALID,
                &mut self.psd_counts,
                sensors.psd_counts,
            ),
        )
    }
}

/// Raw sensor readings at step k, as real drivers would report them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Sensors {
    pub header: Header,
    /// Quadrature encoder counts of motors 1 and 4 (homing offset included).
    pub encoder_counts: [i64; 2],
    /// PSD reading of the end effector in PSD resolution steps, x and y.
    pub psd_counts: [i64; 2],
    /// Current the amplifier actually drove over the period that ended at k (after saturation).
    pub applied_current_a: [f64; 2],
    /// [`sensor_flags`].
    pub flags: u32,
}

/// Ground truth at step k: for evaluation and recording only, never read by the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Truth {
    pub header: Header,
    pub q_rad: [f64; 2],
    pub qd_rad_s: [f64; 2],
    pub position_m: [f64; 2],
    /// Joint torque applied over the period that ended at k.
    pub torque_nm: [f64; 2],
}

/// The controller's answer to Sensors(k): motor currents to hold until the next step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Command {
    pub header: Header,
    pub current_a: [f64; 2],
    /// Step index of the estimate this command used (None: it used none), so that a recording
    /// replays bit for bit in realtime too, where the controller takes the newest estimate.
    pub estimate_seq: Option<u64>,
}

/// The observer's disturbance estimates from Sensors(k).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Estimate {
    pub header: Header,
    /// False until the filters have started, after a reset, or on a non-finite result.
    pub valid: bool,
    /// Joint-space DOB (eq. 24): d̂ in N·m on the active joints.
    pub joint_disturbance_nm: [f64; 2],
    /// Task-space DOB (eq. 31): F̂ in N at the end effector.
    pub task_disturbance_n: [f64; 2],
}

/// Every message type carries a header first.
pub trait Message: Serialize + DeserializeOwned {
    /// The type's name, as `pantograph schema`, the document and the wire's encoding name it.
    const NAME: &'static str;

    fn header(&self) -> &Header;
}

macro_rules! impl_message {
    ($($t:ident),*) => { $(impl Message for $t {
        const NAME: &'static str = stringify!($t);
        fn header(&self) -> &Header { &self.header }
    })* };
}

/// The schema a payload of `M` declares in its Zenoh encoding: `<name>;protocol=<version>`,
/// e.g. `Sensors;protocol=7` (so `application/octet-stream;Sensors;protocol=7` on the wire).
pub fn schema_name<M: Message>() -> String {
    format!("{};protocol={PROTOCOL_VERSION}", M::NAME)
}
impl_message!(
    Sensors,
    Truth,
    Command,
    Estimate,
    TrajectoryRequest,
    PathRequest,
    Ack,
    ConfigRequest,
    ConfigReply,
    ControllerStatus,
    ResetRequest,
    NodeStats,
    ControllerEvent,
    AgentLaunch,
    AgentStop,
    AgentReply,
    LogsRequest,
    LogsReply
);

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("protocol version {found} received, this build speaks {expected}")]
    Version { found: u16, expected: u16 },
    #[error("malformed message: {0}")]
    Malformed(String),
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
}

/// Encodes a message; the only encoder call sites use.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    // postcard into a Vec cannot fail for these types (every sequence knows its length).
    postcard::to_allocvec(message).unwrap_or_default()
}

/// Encodes a message as JSON (the `format=json` view of queryables).
pub fn encode_json<M: Message>(message: &M) -> Vec<u8> {
    serde_json::to_vec(message).unwrap_or_default()
}

/// Decodes a JSON message, refusing another protocol version.
pub fn decode_json<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let message: M =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let found = message.header().version;
    if found != PROTOCOL_VERSION {
        return Err(DecodeError::Version {
            found,
            expected: PROTOCOL_VERSION,
        });
    }
    Ok(message)
}

/// Decodes a message, refusing another protocol version and trailing bytes.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (version, _) = postcard::take_from_bytes::<u16>(bytes)
        .map_err(|e| DecodeError::Malformed(format!("header.version: {e}")))?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::Version {
            found: version,
            expected: PROTOCOL_VERSION,
        });
    }
    let (message, rest) =
        postcard::take_from_bytes::<M>(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes(rest.len()));
    }
    Ok(message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sensors() -> Sensors {
        Sensors {
            header: Header::new(7, 700_000),
            encoder_counts: [1097, -3],
            psd_counts: [15050, 65000],
            applied_current_a: [0.5, -0.25],
            flags: sensor_flags::CURRENT_SATURATED,
        }
    }

    /// An invalid reading is never measured with: the last valid one of that sensor is, the
    /// other sensor's reading is taken, and each invalid sample is counted.
    #[test]
    fn an_invalid_reading_is_replaced_by_the_last_valid_one_of_its_sensor() {
        let mut last = LastValid::default();
        let mut s = sensors();
        let mut first = s;
        first.flags = sensor_flags::PSD_INVALID;
        // Nothing valid yet: the reading is all there is.
        assert_eq!(last.counts(&first), (s.encoder_counts, s.psd_counts));
        assert_eq!(last.counts(&s), (s.encoder_counts, s.psd_counts));
        let valid = s;
        s.encoder_counts = [1, 2];
        s.psd_counts = [3, 4];
        s.flags = sensor_flags::PSD_INVALID | sensor_flags::CURRENT_SATURATED;
        assert_eq!(last.counts(&s), ([1, 2], valid.psd_counts));
        s.flags = sensor_flags::ENCODER_INVALID;
        assert_eq!(last.counts(&s), ([1, 2], [3, 4]));
        s.flags = sensor_flags::ENCODER_INVALID | sensor_flags::PSD_INVALID;
        s.encoder_counts = [9, 9];
        s.psd_counts = [9, 9];
        assert_eq!(last.counts(&s), ([1, 2], [3, 4]));
        assert_eq!(last.invalid, 4);
    }

    // The golden bytes of every message are `golden`'s, checked against docs/protocol.md.

    #[test]
    fn wrong_version_names_both() {
        let mut s = sensors();
        s.header.version = 9;
        let err = decode::<Sensors>(&encode(&s)).unwrap_err();
        assert_eq!(
            err,
            DecodeError::Version {
                found: 9,
                expected: PROTOCOL_VERSION
            }
        );
        assert!(
            err.to_string().contains('9')
                && err.to_string().contains(&PROTOCOL_VERSION.to_string())
        );
    }

    #[test]
    fn trailing_and_truncated_bytes_are_refused() {
        let mut bytes = encode(&sensors());
        bytes.push(0);
        assert_eq!(
            decode::<Sensors>(&bytes),
            Err(DecodeError::TrailingBytes(1))
        );
        bytes.truncate(bytes.len() - 4);
        assert!(matches!(
            decode::<Sensors>(&bytes),
            Err(DecodeError::Malformed(_))
        ));
        assert!(matches!(
            decode::<Sensors>(&[]),
            Err(DecodeError::Malformed(_))
        ));
    }

    #[test]
    fn json_view_round_trips_and_checks_the_version() {
        let e = Estimate {
            header: Header::new(4, 5),
            valid: true,
            joint_disturbance_nm: [1e-5, -2e-5],
            task_disturbance_n: [3e-3, 0.0],
        };
        let text = String::from_utf8(encode_json(&e)).unwrap();
        assert!(
            text.starts_with("{\"header\":{\"version\":7,\"epoch\":0,\"seq\":4"),
            "{text}"
        );
        assert!(
            text.contains("\"task_disturbance_n\":[0.003,0.0]"),
            "{text}"
        );
        assert_eq!(decode_json::<Estimate>(text.as_bytes()).unwrap(), e);
        let wrong = text.replace("\"version\":7", "\"version\":1");
        assert!(matches!(
            decode_json::<Estimate>(wrong.as_bytes()),
            Err(DecodeError::Version { found: 1, .. })
        ));
        let req = r#"{"header":{"version":7,"epoch":0,"seq":0,"stamp_ns":0},"command":{"circle":{"center_m":[0.015,0.065],"radius_m":5e-5,"period_s":2.0,"turns":1.0,"ramp_s":0.5}}}"#;
        let parsed: TrajectoryRequest = decode_json(req.as_bytes()).unwrap();
        assert!(matches!(parsed.command, TrajectoryCommand::Circle(c) if c.radius_m == 5e-5));
        let stop = r#"{"header":{"version":7,"epoch":0,"seq":0,"stamp_ns":0},"command":"stop"}"#;
        assert_eq!(
            decode_json::<TrajectoryRequest>(stop.as_bytes())
                .unwrap()
                .command,
            TrajectoryCommand::Stop
        );
    }

    proptest! {
        #[test]
        fn round_trip(seq: u64, stamp: u64, c0: i64, c1: i64, x: f64, y: f64, flags: u32) {
            let s = Sensors {
                header: Header::new(seq, stamp),
                encoder_counts: [c0, c1],
                psd_counts: [c1, c0],
                applied_current_a: [x, y],
                flags,
            };
            let back: Sensors = decode(&encode(&s)).unwrap();
            prop_assert_eq!(back.header, s.header);
            prop_assert_eq!(back.encoder_counts, s.encoder_counts);
            prop_assert_eq!(back.applied_current_a[0].to_bits(), x.to_bits());
            prop_assert_eq!(back.applied_current_a[1].to_bits(), y.to_bits());
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            decode_as_every_type(&bytes);
        }
    }

    /// Decodes as every message type (and as JSON): only errors, never a panic.
    fn decode_as_every_type(bytes: &[u8]) {
        let _ = decode::<Sensors>(bytes);
        let _ = decode::<Truth>(bytes);
        let _ = decode::<Command>(bytes);
        let _ = decode::<Estimate>(bytes);
        let _ = decode::<TrajectoryRequest>(bytes);
        let _ = decode::<Ack>(bytes);
        let _ = decode::<ConfigRequest>(bytes);
        let _ = decode::<ConfigReply>(bytes);
        let _ = decode::<ControllerStatus>(bytes);
        let _ = decode::<ResetRequest>(bytes);
        let _ = decode::<NodeStats>(bytes);
        let _ = decode_json::<TrajectoryRequest>(bytes);
        let _ = decode_json::<ConfigRequest>(bytes);
        let _ = decode_json::<ResetRequest>(bytes);
    }

    /// Valid encodings of every request and reply, for mutation.
    fn valid_encodings() -> Vec<Vec<u8>> {
        let h = Header::new(7, 9).in_epoch(3);
        vec![
            encode(&sensors()),
            encode(&TrajectoryRequest {
                header: h,
                command: TrajectoryCommand::Circle(CircleParams {
                    center_m: [0.015, 0.06],
                    radius_m: 5e-5,
                    period_s: 2.0,
                    turns: 1.0,
                    ramp_s: 0.5,
                }),
            }),
            encode(&ConfigRequest {
                header: h,
                measurement: Some(Measurement::Task),
                dob: Some(true),
                kp_per_s2: Some(1.0),
                kv_per_s: None,
            }),
            encode(&ResetRequest {
                header: h,
                seed: 1,
                position_m: Some([0.01, 0.06]),
                measurement: None,
                dob: None,
            }),
            encode(&NodeStats {
                header: h,
                node: Node::Controller,
                stepping: Stepping::Lockstep,
                uptime_s: 1.0,
                steps: 2,
                step_rate_hz: 3.0,
                decode_errors: 0,
                stale_samples: 0,
                overruns: 0,
                latency_p50_us: 0.0,
                latency_p99_us: 0.0,
                latency_max_us: 0.0,
                bad_requests: 4,
                injected: Some(Injected {
                    dropped: 5,
                    late: 6,
                }),
                realtime: RealtimeApplied::default(),
                counters: NodeCounters::Controller(ControllerCounters {
                    estimates_missing: 1,
                    ..Default::default()
                }),
            }),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0001),
            ..ProptestConfig::with_cases(20_000)
        })]

        /// Valid messages with bytes flipped, cut or appended, and huge length prefixes
        /// spliced in: decoding any of them as any type only ever fails cleanly.
        #[test]
        fn mutated_messages_never_panic(which in 0usize..5, at in any::<usize>(), byte in any::<u8>(),
                                        op in 0u8..4, cut in any::<usize>()) {
            let mut bytes = valid_encodings().swap_remove(which);
            let i = at % bytes.len();
            match op {
                0 => bytes[i] = byte,
                1 => bytes.truncate(cut % bytes.len()),
                2 => bytes.push(byte),
                // A varint length of 2^63 where a string or sequence length may be.
                _ => {
                    let tail = bytes.split_off(i);
                    bytes.extend_from_slice(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
                    bytes.extend(tail);
                }
            }
            decode_as_every_type(&bytes);
        }
    }
}
