#!/usr/bin/env python3
"""A client of a running robot in Python, written from docs/protocol.md alone: commands a
circle on `panto/<robot>/controller/trajectory`, then follows the observer's estimates on
`panto/<robot>/observer/estimate` and the controller's status until the circle is done (or
`--count` estimates came). Prints one JSON object per estimate and a last one with the outcome.

    python3 panto_client.py --connect tcp/127.0.0.1:7447 --diameter-m 100e-6 --count 50

Dependencies: eclipse-zenoh (pip) and panto_codec.py beside it.
"""

import argparse
import json
import os
import queue
import sys
import time

import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import panto_codec as pc  # noqa: E402


def ask(session, key, name, payload, timeout):
    """The first reply to a query on `key` decoded as `name`, or an error text."""
    replies = session.get(key, payload=payload, timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return pc.decode(name, reply.ok.payload.to_bytes())
        return {"error": reply.err.payload.to_string()}
    return {"error": f"no reply on {key} within {timeout} s"}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    parser.add_argument("--robot", default="r0")
    parser.add_argument("--center-m", type=float, nargs=2, default=[0.015, 0.065])
    parser.add_argument("--diameter-m", type=float, default=100e-6)
    parser.add_argument("--period-s", type=float, default=2.0)
    parser.add_argument("--turns", type=float, default=1.0)
    parser.add_argument("--ramp-s", type=float, default=0.5)
    parser.add_argument("--count", type=int, default=20, help="estimates to follow at most")
    parser.add_argument("--timeout-s", type=float, default=30.0)
    args = parser.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    base = f"panto/{args.robot}"
    estimates = queue.Queue()
    with zenoh.open(conf) as session:
        # Subscribed first: no estimate after the circle's start is missed.
        sub = session.declare_subscriber(
            f"{base}/observer/estimate", lambda s: estimates.put(s.payload.to_bytes()))
        request = pc.encode("TrajectoryRequest", {
            "header": pc.header(),
            "command": {"circle": {
                "center_m": args.center_m,
                "radius_m": args.diameter_m / 2,
                "period_s": args.period_s,
                "turns": args.turns,
                "ramp_s": args.ramp_s,
            }},
        })
        ack = ask(session, f"{base}/controller/trajectory", "Ack", request, 5.0)
        if not ack.get("accepted"):
            print(json.dumps({"accepted": False, "reason": ack.get("reason", ack.get("error"))}))
            sys.exit(1)
        followed, motion, deadline = 0, None, time.monotonic() + args.timeout_s
        while followed < args.count and time.monotonic() < deadline:
            try:
                payload = estimates.get(timeout=1.0)
            except queue.Empty:
                continue
            try:
                estimate = pc.decode("Estimate", payload)
            except pc.DecodeError as e:
                print(json.dumps({"undecodable": str(e)}), flush=True)
                continue
            followed += 1
            print(json.dumps(estimate), flush=True)
        status = ask(session, f"{base}/controller/status", "ControllerStatus", None, 5.0)
        motion = status.get("motion", status.get("error"))
        sub.undeclare()
    print(json.dumps({"accepted": True, "estimates": followed, "motion": motion}))
    sys.exit(0 if followed == args.count else 1)


if __name__ == "__main__":
    main()
