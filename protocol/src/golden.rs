//! One example of every message and request, with its bytes field by field: the golden bytes
//! `docs/protocol.md` shows. [`reference`] writes that part of the document; a test checks the
//! document holds exactly it, and that each example's bytes are [`encode`]'s and decode back to
//! the example, so the document cannot drift from the code.

use crate::agent::{AgentLaunch, AgentReply, AgentStatus, AgentStop, BundleFile};
use crate::agent::{LogsReply, LogsRequest, NodeRun, RunState};
use crate::requests::*;
use crate::wire::{fields, WireField};
use crate::{
    encode, encode_json, sensor_flags, Command, Estimate, Header, Message, Node, Sensors, Stepping,
    Truth,
};

/// One message as the document shows it.
#[derive(Debug, Clone)]
pub struct Example {
    /// The Rust type's name, which the schemas and the document use too.
    pub name: &'static str,
    /// Where it travels, e.g. `panto/<robot>/plant/sensors`.
    pub key: &'static str,
    /// Who sends it, and when.
    pub role: &'static str,
    pub bytes: Vec<u8>,
    /// The same value in the JSON view (`?format=json`).
    pub json: String,
    pub fields: Vec<WireField>,
    /// Whether the bytes decode back to the value (checked when the example is made).
    pub round_trips: bool,
}

fn example<M: Message + PartialEq>(
    name: &'static str,
    key: &'static str,
    role: &'static str,
    value: M,
) -> Example {
    let bytes = encode(&value);
    Example {
        name,
        key,
        role,
        round_trips: crate::decode::<M>(&bytes).as_ref() == Ok(&value),
        json: String::from_utf8_lossy(&encode_json(&value)).into_owned(),
        fields: fields(&value).unwrap_or_default(),
        bytes,
    }
}

/// The header of the examples: step 7 of run 2, at 0.7 ms.
fn header() -> Header {
    Header::new(7, 700_000).in_epoch(2)
}

/// Every message and request, streams first.
pub fn examples() -> Vec<Example> {
    let mut all = streams();
    all.extend(controller_requests());
    all.extend(node_requests());
    all.extend(agent_requests());
    all
}

fn streams() -> Vec<Example> {
    vec![
        example(
            "Sensors",
            "panto/<robot>/plant/sensors",
            "published by the plant at every step k",
            Sensors {
                header: header(),
                encoder_counts: [1097, -3],
                psd_counts: [15050, 65000],
                applied_current_a: [0.5, -0.25],
                flags: sensor_flags::CURRENT_SATURATED,
            },
        ),
        example(
            "Truth",
            "panto/<robot>/plant/truth",
            "published by a simulated plant at every step k, for recording and scoring only",
            Truth {
                header: header(),
                q_rad: [1.5, 0.25],
                qd_rad_s: [0.0, -0.5],
                position_m: [0.015, 0.065],
                torque_nm: [0.125, 0.0],
            },
        ),
        example(
            "Command",
            "panto/<robot>/controller/command",
            "published by the controller in answer to Sensors(k), with the same header",
            Command {
                header: header(),
                current_a: [1.0, -1.0],
                estimate_seq: Some(6),
            },
        ),
        example(
            "Estimate",
            "panto/<robot>/observer/estimate",
            "published by the observer in answer to Sensors(k), with the same header",
            Estimate {
                header: header(),
                valid: true,
                joint_disturbance_nm: [0.001, -0.002],
                task_disturbance_n: [0.5, 0.0],
            },
        ),
        example(
            "ControllerEvent",
            "panto/<robot>/controller/event",
            "published by the controller on each change of its state, stamped with the first step it applies to",
            ControllerEvent {
                header: header(),
                change: ControllerChange::Config(ConfigRequest {
                    header: header(),
                    measurement: Some(Measurement::Task),
                    dob: Some(true),
                    kp_per_s2: None,
                    kv_per_s: None,
                }),
            },
        ),
    ]
}

fn controller_requests() -> Vec<Example> {
    vec![
        example(
            "TrajectoryRequest",
            "panto/<robot>/controller/trajectory",
            "query payload: a circle, a point to hold, an uploaded path, or stop; answered with an Ack",
            TrajectoryRequest {
                header: header(),
                command: TrajectoryCommand::Circle(CircleParams {
                    center_m: [0.015, 0.065],
                    radius_m: 5e-5,
                    period_s: 2.0,
                    turns: 1.0,
                    ramp_s: 0.5,
                }),
            },
        ),
        example(
            "PathRequest",
            "panto/<robot>/controller/path",
            "query payload: one part of a timed path's upload (begin, points, end); answered with an Ack, `end` once every sample is checked",
            PathRequest {
                header: header(),
                upload: 7,
                part: PathPart::Points {
                    offset: 4096,
                    points: vec![PathPoint {
                        position_m: [0.015, 0.065],
                        velocity_m_s: [0.01, 0.0],
                        acceleration_m_s2: [0.0, 0.05],
                        line: 12,
                        rapid: false,
                    }],
                },
            },
        ),
        example(
            "Ack",
            "reply on panto/<robot>/controller/trajectory and path, and panto/<robot>/<node>/reset",
            "whether the request was taken; a refusal names the field at fault",
            Ack {
                header: header(),
                accepted: false,
                reason: "radius_m: must be positive".into(),
            },
        ),
        example(
            "ConfigRequest",
            "panto/<robot>/controller/config",
            "query payload: fields to change (None: unchanged); answered with a ConfigReply",
            ConfigRequest {
                header: header(),
                measurement: Some(Measurement::Joint),
                dob: Some(false),
                kp_per_s2: Some(40000.0),
                kv_per_s: None,
            },
        ),
        example(
            "ConfigReply",
            "reply on panto/<robot>/controller/config",
            "the controller's configuration after the request",
            ConfigReply {
                header: header(),
                accepted: true,
                reason: String::new(),
                measurement: Measurement::Joint,
                dob: false,
                kp_per_s2: 40000.0,
                kv_per_s: 400.0,
                rate_hz: 10000.0,
                estimate_delay_steps: 1,
            },
        ),
        example(
            "ControllerStatus",
            "reply on panto/<robot>/controller/status",
            "the controller's motion state (a query without payload)",
            ControllerStatus {
                header: header(),
                measurement: Measurement::Task,
                dob: true,
                dob_weight: 1.0,
                motion: MotionState::Moving,
                start_seq: Some(5000),
                trajectory_time_s: 0.25,
                trajectory_duration_s: 3.0,
                position_m: Some([0.0155, 0.065]),
                line: 0,
                feed_override: 1.0,
                paused: false,
            },
        ),
    ]
}

fn node_requests() -> Vec<Example> {
    vec![
        example(
            "ResetRequest",
            "panto/<robot>/<node>/reset",
            "query payload: back to step 0 in run header.epoch; answered with an Ack",
            ResetRequest {
                header: Header::new(0, 0).in_epoch(3),
                seed: 1,
                position_m: Some([0.015, 0.065]),
                measurement: None,
                dob: None,
            },
        ),
        example(
            "NodeStats",
            "reply on panto/<robot>/<node>/stats",
            "a node's counters (a query without payload, or with an Ack as payload)",
            NodeStats {
                header: header(),
                node: Node::Plant,
                stepping: Stepping::Realtime,
                uptime_s: 0.5,
                steps: 300,
                step_rate_hz: 1000.0,
                decode_errors: 1,
                stale_samples: 2,
                overruns: 3,
                latency_p50_us: 50.0,
                latency_p99_us: 120.0,
                latency_max_us: 250.0,
                bad_requests: 4,
                injected: None,
                realtime: RealtimeApplied {
                    fifo_priority: Some(80),
                    idle: false,
                    cpus: vec![1],
                    memory_locked: true,
                    refused: vec![],
                },
                counters: NodeCounters::Plant(PlantCounters {
                    braked_steps: 9,
                    watchdog_trips: 1,
                    controllers_alive: 1,
                    last_brake: Some(Brake {
                        step: 120,
                        reason: BrakeReason::Watchdog,
                    }),
                    ..Default::default()
                }),
            },
        ),
    ]
}

fn agent_requests() -> Vec<Example> {
    let status = AgentStatus {
        host: "lab-a".into(),
        robot: "r0".into(),
        hash: "9f2c".into(),
        nodes: vec![NodeRun {
            node: "plant-sim".into(),
            pid: Some(4242),
            state: RunState::Running,
            restart: "on-failure".into(),
            restarts: 0,
            last_exit: String::new(),
        }],
        bad_requests: 0,
    };
    vec![
        example(
            "AgentLaunch",
            "panto/@agent/<host>/launch",
            "query payload: one host's part of a manifest; answered with an AgentReply",
            AgentLaunch {
                header: Header::new(0, 0),
                host: "lab-a".into(),
                manifest: "robot = \"r0\"\n".into(),
                files: vec![BundleFile {
                    path: "robot.toml".into(),
                    text: "[robot]\n".into(),
                }],
                hash: "9f2c".into(),
            },
        ),
        example(
            "AgentStop",
            "panto/@agent/<host>/stop",
            "query payload: the nodes to stop (none: all); answered with an AgentReply",
            AgentStop {
                header: Header::new(0, 0),
                nodes: vec!["controller".into()],
            },
        ),
        example(
            "AgentReply",
            "reply on panto/@agent/<host>/{launch,stop,status}",
            "whether the request was taken, and what the agent runs",
            AgentReply {
                header: Header::new(0, 0),
                accepted: true,
                reason: String::new(),
                status,
            },
        ),
        example(
            "LogsRequest",
            "panto/@agent/<host>/logs",
            "query payload: a node's log lines from number `from` on; answered with a LogsReply",
            LogsRequest {
                header: Header::new(0, 0),
                node: "observer".into(),
                from: 10,
            },
        ),
        example(
            "LogsReply",
            "reply on panto/@agent/<host>/logs",
            "the lines kept from `from` on",
            LogsReply {
                header: Header::new(0, 0),
                accepted: true,
                reason: String::new(),
                first: 10,
                lines: vec!["observer ready".into()],
                next: 11,
                dropped: 0,
            },
        ),
    ]
}

/// Marks the start of the generated part of `docs/protocol.md`.
pub const BEGIN: &str = "<!-- golden bytes: generated by panto_protocol::golden::reference -->";
/// Marks its end.
pub const END: &str = "<!-- end of golden bytes -->";

/// The generated part of `docs/protocol.md`: every example with its bytes field by field, its
/// whole hex and its JSON view.
pub fn reference() -> String {
    let mut out = String::new();
    out.push_str(BEGIN);
    out.push('\n');
    for e in examples() {
        out.push_str(&format!("\n### {}\n\n`{}`: {}.\n\n", e.name, e.key, e.role));
        out.push_str("| bytes | field | wire type | value |\n|---|---|---|---|\n");
        for f in &e.fields {
            let value = f.value.replace('|', "\\|").replace('\n', "\\n");
            out.push_str(&format!(
                "| `{}` | `{}` | {} | {} |\n",
                hex(&f.bytes, " "),
                f.path,
                f.wire,
                value
            ));
        }
        out.push_str(&format!(
            "\nWhole ({} bytes):\n\n```text\n{}\n```\n\nJSON view:\n\n```json\n{}\n```\n",
            e.bytes.len(),
            hex(&e.bytes, ""),
            e.json
        ));
    }
    out.push('\n');
    out.push_str(END);
    out
}

/// Bytes as lower-case hex, `separator` between bytes.
pub fn hex(bytes: &[u8], separator: &str) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(separator)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_example_is_its_encoding_field_by_field_and_decodes_back() {
        let all = examples();
        assert_eq!(all.len(), 18, "one example per message and request");
        for e in &all {
            assert!(e.round_trips, "{}", e.name);
            let joined: Vec<u8> = e.fields.iter().flat_map(|f| f.bytes.clone()).collect();
            assert_eq!(
                joined, e.bytes,
                "{}: the fields' bytes are the encoding",
                e.name
            );
            assert_eq!(e.fields[0].path, "header.version", "{}", e.name);
        }
    }

    #[test]
    fn the_fields_name_paths_wire_types_and_values() {
        let sensors = &examples()[0];
        let row = |path: &str| {
            sensors
                .fields
                .iter()
                .find(|f| f.path == path)
                .unwrap_or_else(|| panic!("{path}"))
                .clone()
        };
        let stamp = row("header.stamp_ns");
        assert_eq!(
            (stamp.wire, hex(&stamp.bytes, "")),
            ("u64 varint", "e0dc2a".into())
        );
        let counts = row("encoder_counts[1]");
        assert_eq!(
            (counts.wire, counts.bytes),
            ("i64 zigzag varint", vec![0x05])
        );
        let current = row("applied_current_a[0]");
        assert_eq!(current.bytes, 0.5f64.to_le_bytes());
        let stats = examples()
            .into_iter()
            .find(|e| e.name == "NodeStats")
            .unwrap();
        let paths: Vec<&str> = stats.fields.iter().map(|f| f.path.as_str()).collect();
        for path in [
            "realtime.cpus",
            "realtime.cpus[0]",
            "counters",
            "counters.plant.last_brake",
            "counters.plant.last_brake.reason",
        ] {
            assert!(paths.contains(&path), "{path} in {paths:?}");
        }
    }

    /// The document shows exactly what the code encodes. After a deliberate change of the
    /// wire format (and of PROTOCOL_VERSION), `PANTOGRAPH_BLESS=1 cargo test -p
    /// panto-protocol` writes the new part into the document.
    #[test]
    fn the_protocol_document_shows_these_bytes() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md");
        let doc = std::fs::read_to_string(path).unwrap();
        let (Some(start), Some(end)) = (doc.find(BEGIN), doc.find(END)) else {
            panic!("docs/protocol.md has no {BEGIN} ... {END} part");
        };
        let shown = &doc[start..end + END.len()];
        let wanted = reference();
        if shown != wanted && std::env::var_os("PANTOGRAPH_BLESS").is_some() {
            let blessed = format!("{}{}{}", &doc[..start], wanted, &doc[end + END.len()..]);
            std::fs::write(path, blessed).unwrap();
            return;
        }
        assert!(
            shown == wanted,
            "docs/protocol.md's golden bytes differ from the code's: a wire change needs a new PROTOCOL_VERSION, then PANTOGRAPH_BLESS=1 cargo test -p panto-protocol"
        );
    }
}
