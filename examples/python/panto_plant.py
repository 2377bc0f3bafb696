#!/usr/bin/env python3
"""A pantograph plant node in Python, written from docs/protocol.md: a five-bar linkage with its
own simplified dynamics (lumped link masses), the link-length errors and the encoder and PSD
quantisation read from the same robot configuration (TOML) as the Rust nodes. Joint space
(encoders through the nominal model) is visibly wrong on it, task space (the PSD) is not.

    python3 panto_plant.py --config deploy/robot.toml --connect tcp/127.0.0.1:7447

It publishes Sensors and Truth, follows Commands, serves stats and reset, holds its liveliness
token, brakes on the watchdog (realtime) or the step timeout (lockstep), and refuses malformed,
wrong-version and wildcard requests. `--break reset|late|version` makes it misbehave in one
way each, for the conformance kit's own tests:

- reset:   accepts a reset but stays in its old run;
- late:    follows commands of another run and late ones;
- version: speaks protocol version 5.

Dependencies: eclipse-zenoh (pip) and panto_codec.py beside it.
"""

import argparse
import json
import math
import os
import queue
import random
import sys
import threading
import time
import tomllib

import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import panto_codec as pc  # noqa: E402

# Sensors flags (docs/protocol.md, "Sensors flags").
WATCHDOG_BRAKE, CURRENT_SATURATED, STEP_REFUSED, CONTROLLER_CONFLICT = 1, 2, 4, 8
REST_RAD_S = 1.0e-5
REQUEST_LIMIT = 256 * 1024
REPUBLISH_S = 0.2
BRAKE_LIMIT_S = 5.0


class Mechanism:
    """The five-bar with the configuration's actual link lengths (nominal + Δl), masses lumped:
    each crank carries its rod and half of the distal link at its elbow, the end effector the
    payload and the other halves. M(q) = diag(J1, J4) + m·JᵀJ, the end effector's Coriolis
    term m·Jᵀ(J̇q̇) by a difference along q̇, Coulomb and viscous friction, semi-implicit Euler."""

    def __init__(self, config):
        robot, unc = config["robot"], config["uncertainty"]
        links = robot["links"]
        nominal = [links[f"l{i}_m"] for i in range(5)]
        self.l = [n + d for n, d in zip(nominal, unc["delta_l_m"])]
        m = [mass * unc["mass_scale"] for mass in robot["link_mass_kg"]]
        l1, l4 = self.l[1], self.l[4]
        jm = robot["rotor_inertia_kgm2"] * robot["gear_ratio"] ** 2
        self.j1 = jm + m[0] * l1 * l1 / 3 + 0.5 * m[1] * l1 * l1
        self.j4 = jm + m[3] * l4 * l4 / 3 + 0.5 * m[2] * l4 * l4
        self.mp = robot["payload_kg"] + unc["extra_payload_kg"] + 0.5 * (m[1] + m[2])
        self.kt = robot["torque_constant_nm_per_a"] * unc["torque_constant_scale"]
        self.gear = robot["gear_ratio"]
        self.limit = robot["current_limit_a"]
        self.tc = robot["coulomb_friction_nm"] + unc["extra_coulomb_friction_nm"]
        self.bv = robot["viscous_friction_nm_s_per_rad"] + unc["extra_viscous_friction_nm_s_per_rad"]
        self.eps = robot["friction_smoothing_rad_s"]

    def pose(self, q1, q4):
        """The end effector P (the elbows-out branch the Rust model closes) and ∂P/∂q, from
        the two distal constraints |P − B|² = l²; None where the loop cannot close."""
        l0, l1, l2, l3, l4 = self.l
        c1, s1, c4, s4 = math.cos(q1), math.sin(q1), math.cos(q4), math.sin(q4)
        bx, by, cx, cy = l1 * c1, l1 * s1, l0 + l4 * c4, l4 * s4
        dx, dy = cx - bx, cy - by
        d2 = dx * dx + dy * dy
        if d2 < 1e-24:
            return None
        alpha = 0.5 * (l2 * l2 - l3 * l3 + d2) / d2
        beta2 = l2 * l2 / d2 - alpha * alpha
        if beta2 < 0:
            return None
        beta = math.sqrt(beta2)
        px, py = bx + alpha * dx - beta * dy, by + alpha * dy + beta * dx
        a00, a01, a10, a11 = px - bx, py - by, px - cx, py - cy
        b1 = l1 * (a01 * c1 - a00 * s1)
        b4 = l4 * (a11 * c4 - a10 * s4)
        det = a00 * a11 - a01 * a10
        if abs(det) < 1e-12:
            return None
        # J = A⁻¹ diag(b1, b4)
        return (px, py), ((a11 * b1 / det, -a01 * b4 / det), (-a10 * b1 / det, a00 * b4 / det))

    def forward(self, q1, q4):
        pose = self.pose(q1, q4)
        return None if pose is None else pose[0]

    def inverse(self, x, y):
        """Joint angles at (x, y), elbows out."""
        l0, l1, l2, l3, l4 = self.l
        r1 = math.hypot(x, y)
        r4 = math.hypot(x - l0, y)
        c1 = (l1 * l1 + r1 * r1 - l2 * l2) / (2 * l1 * r1)
        c4 = (l4 * l4 + r4 * r4 - l3 * l3) / (2 * l4 * r4)
        if not (-1 <= c1 <= 1 and -1 <= c4 <= 1):
            raise ValueError(f"position_m: ({x}, {y}) is out of reach")
        return math.atan2(y, x) + math.acos(c1), math.atan2(y, x - l0) - math.acos(c4)

    def acceleration(self, q, qd, torque):
        now = self.pose(*q)
        h = 1e-4
        ahead = self.pose(q[0] + qd[0] * h, q[1] + qd[1] * h)
        if now is None or ahead is None:
            return None
        (j00, j01), (j10, j11) = now[1]
        (n00, n01), (n10, n11) = ahead[1]
        w0, w1 = qd
        # J̇q̇ ≈ (J(q + q̇h) − J(q))/h · q̇
        g0 = ((n00 - j00) * w0 + (n01 - j01) * w1) / h
        g1 = ((n10 - j10) * w0 + (n11 - j11) * w1) / h
        mp = self.mp
        m00 = self.j1 + mp * (j00 * j00 + j10 * j10)
        m01 = mp * (j00 * j01 + j10 * j11)
        m11 = self.j4 + mp * (j01 * j01 + j11 * j11)
        tc, eps, bv = self.tc, self.eps, self.bv
        r0 = torque[0] - tc * math.tanh(w0 / eps) - bv * w0 - mp * (j00 * g0 + j10 * g1)
        r1 = torque[1] - tc * math.tanh(w1 / eps) - bv * w1 - mp * (j01 * g0 + j11 * g1)
        det = m00 * m11 - m01 * m01
        if not det > 0:
            return None
        return (m11 * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det


class Plant:
    """The mechanism's state, its amplifier and its sensors, one control period at a time."""

    def __init__(self, config, position, seed):
        self.mech = Mechanism(config)
        sensors = config["sensors"]
        self.rad_per_count = 2 * math.pi / (sensors["encoder_lines"] * sensors["encoder_quadrature"])
        self.offsets = sensors["encoder_homing_offset_counts"]
        self.psd_res = sensors["psd_resolution_m"]
        self.psd_noise = sensors["psd_noise_m"]
        self.period = 1.0 / config["control"]["rate_hz"]
        self.substeps = max(1, config["plant"]["integration_substeps"])
        self.rng = random.Random(seed)
        self.q = list(self.mech.inverse(*position))
        self.qd = [0.0, 0.0]
        self.current = [0.0, 0.0]
        self.torque = [0.0, 0.0]
        self.flags = 0
        self.counters = {"saturated_steps": 0, "refused_steps": 0, "braked_steps": 0}
        self.steps = 0

    def moving(self):
        return max(abs(w) for w in self.qd) > REST_RAD_S

    def step(self, current, flags=0):
        """Holds `current` (amperes) for one period."""
        self.steps += 1
        self.flags = flags
        if not all(math.isfinite(c) for c in current):
            self.counters["refused_steps"] += 1
            self.flags |= STEP_REFUSED
            current = [0.0, 0.0]
        clipped = [max(-self.mech.limit, min(self.mech.limit, c)) for c in current]
        if clipped != list(current):
            self.counters["saturated_steps"] += 1
            self.flags |= CURRENT_SATURATED
        self.current = clipped
        self.torque = [self.mech.gear * self.mech.kt * c for c in clipped]
        h = self.period / self.substeps
        for _ in range(self.substeps):
            a = self.mech.acceleration(self.q, self.qd, self.torque)
            if a is None:
                self.counters["refused_steps"] += 1
                self.flags |= STEP_REFUSED
                self.qd = [0.0, 0.0]
                return
            self.qd = [self.qd[i] + h * a[i] for i in range(2)]
            self.q = [self.q[i] + h * self.qd[i] for i in range(2)]

    def brake(self):
        self.counters["braked_steps"] += 1
        self.step([0.0, 0.0], WATCHDOG_BRAKE)

    def position(self):
        return self.mech.forward(*self.q) or (math.nan, math.nan)

    def reading(self):
        x, y = self.position()
        enc = [math.floor(self.mech.gear * self.q[i] / self.rad_per_count) + self.offsets[i] for i in range(2)]
        noise = [self.rng.gauss(0.0, self.psd_noise) if self.psd_noise > 0 else 0.0 for _ in range(2)]
        psd = [round((p + n) / self.psd_res) if math.isfinite(p) else 0 for p, n in zip((x, y), noise)]
        return enc, psd


class Node:
    def __init__(self, args, config):
        self.args = args
        self.config = config
        self.robot = args.robot
        self.version = 5 if args.break_ == "version" else pc.PROTOCOL_VERSION
        self.start = tuple(args.start) if args.start else tuple(config["trajectory"]["center_m"])
        self.plant = Plant(config, self.start, args.seed)
        self.epoch = int(time.time_ns()) & 0x7FFFFFFF
        self.k = 0
        self.lock = threading.Lock()
        self.commands = queue.Queue()
        self.decode_errors = 0
        self.bad_requests = 0
        self.stale = 0
        self.trips = 0
        self.last_brake = None
        self.controllers = set()
        self.started = time.monotonic()
        self.last_publish = 0.0
        self.stop = threading.Event()

    def header(self, stamp_ns=None):
        if stamp_ns is None:
            stamp_ns = round(self.k * self.plant.period * 1e9)
        return {"version": self.version, "epoch": self.epoch, "seq": self.k, "stamp_ns": stamp_ns}

    def encode(self, name, value):
        # Every header this node writes carries self.version (5 with --break version).
        return pc.encode(name, value)

    # --- the bus -----------------------------------------------------------------------------

    def open(self, session):
        key = lambda tail: f"panto/{self.robot}/{tail}"  # noqa: E731
        enc = lambda name: zenoh.Encoding(f"application/octet-stream;{name};protocol={self.version}")  # noqa: E731
        self.sensors_pub = session.declare_publisher(
            key("plant/sensors"), encoding=enc("Sensors"), priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        self.truth_pub = session.declare_publisher(
            key("plant/truth"), encoding=enc("Truth"), priority=zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.DROP)
        self.subs = [
            session.declare_subscriber(key("controller/command"), self.on_command),
            session.liveliness().declare_subscriber(
                key("alive/controller/*"), self.on_controller, history=True),
        ]
        self.queryables = [
            session.declare_queryable(key("plant/stats"), self.on_stats),
            session.declare_queryable(key("plant/reset"), self.on_reset),
        ]
        self.reset_key = key("plant/reset")
        self.enc = enc
        # Alive once every queryable is declared.
        self.token = session.liveliness().declare_token(key("alive/plant"))

    def on_command(self, sample):
        try:
            command = pc.decode("Command", sample.payload.to_bytes())
        except (pc.DecodeError, ValueError, IndexError, KeyError):
            with self.lock:
                self.decode_errors += 1
            return
        self.commands.put(command)

    def on_controller(self, sample):
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.controllers.add(str(sample.key_expr))
            else:
                self.controllers.discard(str(sample.key_expr))

    def on_stats(self, query):
        with self.lock:
            stats = self.stats()
        query.reply(query.key_expr, self.encode("NodeStats", stats), encoding=self.enc("NodeStats"))

    def stats(self):
        uptime = time.monotonic() - self.started
        return {
            "header": self.header(time.time_ns()),
            "node": "plant",
            "stepping": self.args.stepping,
            "uptime_s": uptime,
            "steps": self.plant.steps,
            "step_rate_hz": self.plant.steps / uptime if uptime > 0 else 0.0,
            "decode_errors": self.decode_errors,
            "stale_samples": self.stale,
            "overruns": 0,
            "latency_p50_us": 0.0,
            "latency_p99_us": 0.0,
            "latency_max_us": 0.0,
            "bad_requests": self.bad_requests,
            "injected": None,
            "realtime": {"fifo_priority": None, "idle": False, "cpus": [], "memory_locked": False, "refused": []},
            "counters": {"plant": dict(
                self.plant.counters,
                watchdog_trips=self.trips,
                commands_late=0,
                controllers_alive=len(self.controllers),
                controller_conflicts=0,
                last_brake=self.last_brake,
            )},
        }

    def on_reset(self, query):
        """Only a query of exactly this key, with a well-formed request of at most 256 KiB."""
        reason = None
        payload = query.payload.to_bytes() if query.payload is not None else None
        if str(query.key_expr) != self.reset_key:
            reason = f"key: {query.key_expr} is not {self.reset_key}: a reset is asked by its own key"
        elif payload is None or len(payload) == 0:
            reason = "request: a ResetRequest is needed"
        elif len(payload) > REQUEST_LIMIT:
            reason = f"request: {len(payload)} bytes, more than {REQUEST_LIMIT}"
        else:
            try:
                request = pc.decode("ResetRequest", payload)
            except (pc.DecodeError, ValueError, IndexError, KeyError) as e:
                reason = f"request: {e}"
        if reason is None:
            position = request["position_m"] or self.start
            try:
                plant = Plant(self.config, position, request["seed"])
            except ValueError as e:
                reason = str(e)
        with self.lock:
            if reason is None:
                if self.args.break_ != "reset":
                    self.plant = plant
                    self.epoch = request["header"]["epoch"]
                    self.k = 0
                    self.commands = queue.Queue()
                self.publish()
            else:
                self.bad_requests += 1
            ack = {"header": self.header(time.time_ns()), "accepted": reason is None, "reason": reason or ""}
        query.reply(self.reset_key, self.encode("Ack", ack), encoding=self.enc("Ack"))

    def publish(self):
        stamp = time.time_ns() if self.args.stepping == "realtime" else None
        enc, psd = self.plant.reading()
        flags = self.plant.flags | (CONTROLLER_CONFLICT if len(self.controllers) > 1 else 0)
        h = self.header(stamp)
        self.sensors_pub.put(self.encode("Sensors", {
            "header": h, "encoder_counts": enc, "psd_counts": psd,
            "applied_current_a": list(self.plant.current), "flags": flags}))
        x, y = self.plant.position()
        self.truth_pub.put(self.encode("Truth", {
            "header": h, "q_rad": list(self.plant.q), "qd_rad_s": list(self.plant.qd),
            "position_m": [x, y], "torque_nm": list(self.plant.torque)}))
        self.last_publish = time.monotonic()

    # --- the loops ---------------------------------------------------------------------------

    def takes(self, command):
        """Whether `command` answers the current step of the current run."""
        h = command["header"]
        if self.args.break_ == "late":
            return True
        return h["epoch"] == self.epoch and h["seq"] == self.k

    def lockstep(self):
        timeout = self.config["plant"]["step_timeout_s"]
        last_step = time.monotonic()
        while not self.stop.is_set():
            try:
                command = self.commands.get(timeout=0.02)
            except queue.Empty:
                command = None
            with self.lock:
                conflict = len(self.controllers) > 1
                if command is not None and not conflict and self.takes(command):
                    self.plant.step(command["current_a"])
                    self.k += 1
                    self.publish()
                    last_step = time.monotonic()
                    continue
                if command is not None:
                    self.stale += 1
                moving = self.plant.moving()
                if moving and (conflict or time.monotonic() - last_step >= timeout):
                    reason = "controller_conflict" if conflict else (
                        "controller_silent" if self.controllers else "controller_gone")
                    self.trips += 1
                    self.last_brake = {"step": self.k, "reason": reason}
                    limit = math.ceil(BRAKE_LIMIT_S / self.plant.period)
                    for _ in range(limit):
                        if not self.plant.moving():
                            break
                        self.plant.brake()
                        self.k += 1
                        self.publish()
                    last_step = time.monotonic()
                elif time.monotonic() - self.last_publish >= REPUBLISH_S:
                    self.publish()

    def realtime(self):
        period = self.plant.period
        watchdog = self.config["plant"]["watchdog_periods"]
        held, braking = None, False
        deadline = time.monotonic()
        while not self.stop.is_set():
            with self.lock:
                while True:
                    try:
                        c = self.commands.get_nowait()
                    except queue.Empty:
                        break
                    h = c["header"]
                    if self.args.break_ == "late" or (
                            h["epoch"] == self.epoch and (held is None or h["seq"] > held["header"]["seq"])):
                        held = c
                    else:
                        self.stale += 1
                fresh = held is not None and (self.args.break_ == "late" or (
                    held["header"]["epoch"] == self.epoch and 0 <= self.k - held["header"]["seq"] < watchdog))
                if fresh and len(self.controllers) <= 1:
                    self.plant.step(held["current_a"])
                    braking = False
                else:
                    if not braking and held is not None:
                        self.trips += 1
                        self.last_brake = {"step": self.k, "reason": "watchdog"}
                    braking = True
                    self.plant.brake()
                self.k += 1
                self.publish()
            deadline += period
            left = deadline - time.monotonic()
            if left > 0:
                time.sleep(left)
            elif left < -period:
                deadline = time.monotonic()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="robot configuration (TOML), e.g. deploy/robot.toml")
    parser.add_argument("--robot", default="r0")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--stepping", choices=["lockstep", "realtime"], default="lockstep")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--start", type=float, nargs=2, metavar=("X_M", "Y_M"))
    parser.add_argument("--break", dest="break_", choices=["reset", "late", "version"])
    args = parser.parse_args()
    with open(args.config, "rb") as f:
        config = tomllib.load(f)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    node = Node(args, config)
    with zenoh.open(conf) as session:
        node.open(session)
        with node.lock:
            node.publish()
        print(f"panto_plant: robot {args.robot} ({args.stepping}) up, run {node.epoch}", flush=True)
        try:
            node.lockstep() if args.stepping == "lockstep" else node.realtime()
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()
