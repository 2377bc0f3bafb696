"""The pantograph wire protocol (docs/protocol.md) in plain Python: postcard encoding and
decoding of every message and request, written from the document alone.

Values are what `json.loads` gives of the protocol's JSON view: dicts by field name, lists for
arrays and sequences, None for an absent option, a unit variant as its name ("stop"), a variant
with data as {"name": value}. No dependency beyond the standard library.

    import panto_codec
    sensors = panto_codec.decode("Sensors", payload_bytes)
    payload = panto_codec.encode("Command", {"header": ..., "current_a": [0.1, -0.2],
                                             "estimate_seq": None})
"""

import struct

PROTOCOL_VERSION = 7

# Types: "u8" "u16" "u32" "u64" "i64" "f64" "bool" "str", ("array", T, n), ("vec", T),
# ("option", T), or the name of a struct or enum below.
F2 = ("array", "f64", 2)

STRUCTS = {
    "Header": [("version", "u16"), ("epoch", "u32"), ("seq", "u64"), ("stamp_ns", "u64")],
    "Sensors": [
        ("header", "Header"),
        ("encoder_counts", ("array", "i64", 2)),
        ("psd_counts", ("array", "i64", 2)),
        ("applied_current_a", F2),
        ("flags", "u32"),
    ],
    "Truth": [
        ("header", "Header"),
        ("q_rad", F2),
        ("qd_rad_s", F2),
        ("position_m", F2),
        ("torque_nm", F2),
    ],
    "Command": [
        ("header", "Header"),
        ("current_a", F2),
        ("estimate_seq", ("option", "u64")),
    ],
    "Estimate": [
        ("header", "Header"),
        ("valid", "bool"),
        ("joint_disturbance_nm", F2),
        ("task_disturbance_n", F2),
    ],
    "ControllerEvent": [("header", "Header"), ("change", "ControllerChange")],
    "CircleParams": [
        ("center_m", F2),
        ("radius_m", "f64"),
        ("period_s", "f64"),
        ("turns", "f64"),
        ("ramp_s", "f64"),
    ],
    "TrajectoryRequest": [("header", "Header"), ("command", "TrajectoryCommand")],
    "PathPoint": [
        ("position_m", F2),
        ("velocity_m_s", F2),
        ("acceleration_m_s2", F2),
        ("line", "u32"),
        ("rapid", "bool"),
    ],
    "PathRequest": [("header", "Header"), ("upload", "u64"), ("part", "PathPart")],
    "FeedState": [
        ("t0_s", "f64"),
        ("tau0_s", "f64"),
        ("from", "f64"),
        ("to", "f64"),
        ("ramp_s", "f64"),
        ("share", "f64"),
        ("paused", "bool"),
    ],
    "Ack": [("header", "Header"), ("accepted", "bool"), ("reason", "str")],
    "ConfigRequest": [
        ("header", "Header"),
        ("measurement", ("option", "Measurement")),
        ("dob", ("option", "bool")),
        ("kp_per_s2", ("option", "f64")),
        ("kv_per_s", ("option", "f64")),
    ],
    "ConfigReply": [
        ("header", "Header"),
        ("accepted", "bool"),
        ("reason", "str"),
        ("measurement", "Measurement"),
        ("dob", "bool"),
        ("kp_per_s2", "f64"),
        ("kv_per_s", "f64"),
        ("rate_hz", "f64"),
        ("estimate_delay_steps", "u32"),
    ],
    "ControllerStatus": [
        ("header", "Header"),
        ("measurement", "Measurement"),
        ("dob", "bool"),
        ("dob_weight", "f64"),
        ("motion", "MotionState"),
        ("start_seq", ("option", "u64")),
        ("trajectory_time_s", "f64"),
        ("trajectory_duration_s", "f64"),
        ("position_m", ("option", F2)),
        ("line", "u32"),
        ("feed_override", "f64"),
        ("paused", "bool"),
    ],
    "ResetRequest": [
        ("header", "Header"),
        ("seed", "u64"),
        ("position_m", ("option", F2)),
        ("measurement", ("option", "Measurement")),
        ("dob", ("option", "bool")),
    ],
    "NodeStats": [
        ("header", "Header"),
        ("node", "Node"),
        ("stepping", "Stepping"),
        ("uptime_s", "f64"),
        ("steps", "u64"),
        ("step_rate_hz", "f64"),
        ("decode_errors", "u64"),
        ("stale_samples", "u64"),
        ("overruns", "u64"),
        ("latency_p50_us", "f64"),
        ("latency_p99_us", "f64"),
        ("latency_max_us", "f64"),
        ("bad_requests", "u64"),
        ("injected", ("option", "Injected")),
        ("realtime", "RealtimeApplied"),
        ("counters", "NodeCounters"),
    ],
    "Injected": [("dropped", "u64"), ("late", "u64")],
    "RealtimeApplied": [
        ("fifo_priority", ("option", "u8")),
        ("idle", "bool"),
        ("cpus", ("vec", "u16")),
        ("memory_locked", "bool"),
        ("refused", ("vec", "str")),
    ],
    "PlantCounters": [
        ("saturated_steps", "u64"),
        ("refused_steps", "u64"),
        ("braked_steps", "u64"),
        ("watchdog_trips", "u64"),
        ("commands_late", "u64"),
        ("controllers_alive", "u64"),
        ("controller_conflicts", "u64"),
        ("last_brake", ("option", "Brake")),
    ],
    "Brake": [("step", "u64"), ("reason", "BrakeReason")],
    "ObserverCounters": [
        (name, "u64")
        for name in [
            "skipped", "rejected", "resets", "sensors_lost", "sensors_late", "invalid_readings",
        ]
    ],
    "ControllerCounters": [
        (name, "u64")
        for name in [
            "saturated",
            "faults",
            "estimates_fresh",
            "estimates_stale",
            "estimates_missing",
            "estimate_age_p50_us",
            "estimate_age_p99_us",
            "estimate_age_max_us",
            "sensors_lost",
            "sensors_late",
            "estimates_lost",
            "estimates_late",
            "plant_restarts",
            "events_not_announced",
            "invalid_readings",
        ]
    ],
    "AgentLaunch": [
        ("header", "Header"),
        ("host", "str"),
        ("manifest", "str"),
        ("files", ("vec", "BundleFile")),
        ("hash", "str"),
    ],
    "BundleFile": [("path", "str"), ("text", "str")],
    "AgentStop": [("header", "Header"), ("nodes", ("vec", "str"))],
    "AgentReply": [
        ("header", "Header"),
        ("accepted", "bool"),
        ("reason", "str"),
        ("status", "AgentStatus"),
    ],
    "AgentStatus": [
        ("host", "str"),
        ("robot", "str"),
        ("hash", "str"),
        ("nodes", ("vec", "NodeRun")),
        ("bad_requests", "u64"),
    ],
    "NodeRun": [
        ("node", "str"),
        ("pid", ("option", "u32")),
        ("state", "RunState"),
        ("restart", "str"),
        ("restarts", "u32"),
        ("last_exit", "str"),
    ],
    "LogsRequest": [("header", "Header"), ("node", "str"), ("from", "u64")],
    "LogsReply": [
        ("header", "Header"),
        ("accepted", "bool"),
        ("reason", "str"),
        ("first", "u64"),
        ("lines", ("vec", "str")),
        ("next", "u64"),
        ("dropped", "u64"),
    ],
}

# Enums: variants in order (index 0 first), each (name, payload): None for a unit variant, a
# type for a variant holding one value, a list of fields for a variant with named fields.
ENUMS = {
    "Node": [("plant", None), ("observer", None), ("controller", None)],
    "Stepping": [("lockstep", None), ("realtime", None)],
    "Measurement": [("joint", None), ("task", None)],
    "MotionState": [("stopped", None), ("holding", None), ("moving", None), ("done", None)],
    "TrajectoryCommand": [
        ("circle", "CircleParams"),
        ("hold", [("position_m", F2)]),
        ("stop", None),
        ("path", [("upload", "u64")]),
        ("pause", None),
        ("resume", None),
        ("feed_override", [("share", "f64")]),
    ],
    "PathPart": [
        ("begin", [("period_s", "f64"), ("points", "u32")]),
        ("points", [("offset", "u32"), ("points", ("vec", "PathPoint"))]),
        ("end", None),
    ],
    "NodeCounters": [
        ("plant", "PlantCounters"),
        ("observer", "ObserverCounters"),
        ("controller", "ControllerCounters"),
    ],
    "BrakeReason": [
        ("watchdog", None),
        ("controller_gone", None),
        ("controller_silent", None),
        ("controller_conflict", None),
        ("e_stop", None),
        ("drive_fault", None),
    ],
    "ControllerChange": [
        (
            "fresh",
            [
                ("measurement", "Measurement"),
                ("dob", "bool"),
                ("kp_per_s2", "f64"),
                ("kv_per_s", "f64"),
                ("rate_hz", "f64"),
                ("estimate_delay_steps", "u32"),
                ("lockstep", "bool"),
                ("config_toml", "str"),
            ],
        ),
        ("trajectory", "TrajectoryCommand"),
        ("config", "ConfigRequest"),
        (
            "path_samples",
            [
                ("upload", "u64"),
                ("period_s", "f64"),
                ("total", "u32"),
                ("offset", "u32"),
                ("points", ("vec", "PathPoint")),
            ],
        ),
        ("feed", "FeedState"),
    ],
    "RunState": [
        ("running", None),
        ("restarting", None),
        ("exited", None),
        ("gave-up", None),
        ("stopped", None),
    ],
}

MESSAGES = [
    "Sensors", "Truth", "Command", "Estimate", "ControllerEvent", "TrajectoryRequest", "PathRequest",
    "Ack",
    "ConfigRequest", "ConfigReply", "ControllerStatus", "ResetRequest", "NodeStats",
    "AgentLaunch", "AgentStop", "AgentReply", "LogsRequest", "LogsReply",
]

UNSIGNED_BITS = {"u16": 16, "u32": 32, "u64": 64}


class DecodeError(ValueError):
    """Bytes that are not the message asked for (the field is named)."""


class _Reader:
    def __init__(self, data):
        self.data = bytes(data)
        self.at = 0

    def byte(self, field):
        if self.at >= len(self.data):
            raise DecodeError(f"{field}: truncated")
        b = self.data[self.at]
        self.at += 1
        return b

    def take(self, n, field):
        if self.at + n > len(self.data):
            raise DecodeError(f"{field}: truncated")
        chunk = self.data[self.at : self.at + n]
        self.at += n
        return chunk

    def varint(self, bits, field):
        value, shift = 0, 0
        while True:
            b = self.byte(field)
            value |= (b & 0x7F) << shift
            if not b & 0x80:
                break
            shift += 7
            if shift >= bits + 7:
                raise DecodeError(f"{field}: varint too long")
        if value >> bits:
            raise DecodeError(f"{field}: varint out of range")
        return value


def _decode(reader, kind, field):
    if kind == "u8":
        return reader.byte(field)
    if kind in UNSIGNED_BITS:
        return reader.varint(UNSIGNED_BITS[kind], field)
    if kind == "i64":
        z = reader.varint(64, field)
        return (z >> 1) ^ -(z & 1)
    if kind == "f64":
        return struct.unpack("<d", reader.take(8, field))[0]
    if kind == "bool":
        b = reader.byte(field)
        if b > 1:
            raise DecodeError(f"{field}: bool byte {b}")
        return b == 1
    if kind == "str":
        n = reader.varint(64, field)
        try:
            return reader.take(n, field).decode("utf-8")
        except UnicodeDecodeError as e:
            raise DecodeError(f"{field}: {e}") from None
    if isinstance(kind, tuple):
        if kind[0] == "array":
            return [_decode(reader, kind[1], f"{field}[{i}]") for i in range(kind[2])]
        if kind[0] == "vec":
            n = reader.varint(64, field)
            return [_decode(reader, kind[1], f"{field}[{i}]") for i in range(n)]
        if kind[0] == "option":
            tag = reader.byte(field)
            if tag > 1:
                raise DecodeError(f"{field}: option tag {tag}")
            return _decode(reader, kind[1], field) if tag else None
    if kind in STRUCTS:
        return _decode_fields(reader, STRUCTS[kind], field)
    if kind in ENUMS:
        index = reader.varint(32, field)
        variants = ENUMS[kind]
        if index >= len(variants):
            raise DecodeError(f"{field}: variant {index} of {kind}")
        name, payload = variants[index]
        if payload is None:
            return name
        if isinstance(payload, list):
            return {name: _decode_fields(reader, payload, f"{field}.{name}")}
        return {name: _decode(reader, payload, f"{field}.{name}")}
    raise ValueError(f"unknown type {kind!r}")


def _decode_fields(reader, fields, prefix):
    return {
        name: _decode(reader, kind, f"{prefix}.{name}" if prefix else name)
        for name, kind in fields
    }


def decode(message, data):
    """The message `message` (a name of MESSAGES) from its postcard bytes."""
    reader = _Reader(data)
    version = reader.varint(16, "header.version")
    if version != PROTOCOL_VERSION:
        raise DecodeError(
            f"protocol version {version} received, this codec speaks {PROTOCOL_VERSION}"
        )
    reader.at = 0
    value = _decode(reader, message, "")
    if reader.at != len(reader.data):
        raise DecodeError(f"{len(reader.data) - reader.at} trailing bytes after the message")
    return value


def _varint(value):
    out = bytearray()
    while True:
        b = value & 0x7F
        value >>= 7
        if value:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _encode(kind, value):
    if kind == "u8":
        return bytes([value])
    if kind in UNSIGNED_BITS:
        return _varint(value)
    if kind == "i64":
        return _varint(((value << 1) ^ (value >> 63)) & (2**64 - 1))
    if kind == "f64":
        return struct.pack("<d", value)
    if kind == "bool":
        return b"\x01" if value else b"\x00"
    if kind == "str":
        raw = value.encode("utf-8")
        return _varint(len(raw)) + raw
    if isinstance(kind, tuple):
        if kind[0] == "array":
            return b"".join(_encode(kind[1], v) for v in value)
        if kind[0] == "vec":
            return _varint(len(value)) + b"".join(_encode(kind[1], v) for v in value)
        if kind[0] == "option":
            return b"\x00" if value is None else b"\x01" + _encode(kind[1], value)
    if kind in STRUCTS:
        return b"".join(_encode(k, value[name]) for name, k in STRUCTS[kind])
    if kind in ENUMS:
        name = value if isinstance(value, str) else next(iter(value))
        for index, (variant, payload) in enumerate(ENUMS[kind]):
            if variant == name:
                tag = _varint(index)
                if payload is None:
                    return tag
                inner = value[name]
                if isinstance(payload, list):
                    return tag + b"".join(_encode(k, inner[f]) for f, k in payload)
                return tag + _encode(payload, inner)
        raise ValueError(f"{name!r} is not a variant of {kind}")
    raise ValueError(f"unknown type {kind!r}")


def encode(message, value):
    """The postcard bytes of `value`, a message named `message`."""
    return _encode(message, value)


def header(seq=0, stamp_ns=0, epoch=0):
    """A header of this protocol version."""
    return {"version": PROTOCOL_VERSION, "epoch": epoch, "seq": seq, "stamp_ns": stamp_ns}
