"""A Foxglove WebSocket client we did not write the server side of: plain `websockets` speaking
the `foxglove.sdk.v1` subprotocol to `pantograph view`, as Foxglove or Lichtblick would.

    python3 view_client.py WS_URL PANTOGRAPH ENDPOINT

Checks, in order: serverInfo and the advertised channels and services; the controller's gains
as parameters; a safe kp_per_s2 set and echoed, an unsafe one refused with an error status and
the value unchanged; the circle service called; truth and error subscribed and 100 messages of
each decoded with increasing step index while the robot moves; then 10 s without reading,
with the plant's step rate from `pantograph status` against its rate over 3 s of reading. Prints one JSON
object of what it measured; exits non-zero naming the first check that failed.
"""

import asyncio
import json
import struct
import subprocess
import sys
import time

import websockets

WS_URL, PANTOGRAPH, ENDPOINT = sys.argv[1:4]
ROBOT = "r0"
TIMEOUT = 30.0
STALL_S = 10.0
READING_S = 3.0


def fail(what):
    sys.exit(f"view client: {what}")


def plant_steps():
    """The plant's step count and the time it was read, from `pantograph status --json`."""
    out = subprocess.run(
        [PANTOGRAPH, "status", "--json", "--connect", ENDPOINT],
        capture_output=True,
        timeout=30,
        check=False,
    )
    if out.returncode != 0:
        fail(f"pantograph status: {out.stderr.decode()}")
    status = json.loads(out.stdout)
    for s in status["stats"]:
        if s["node"] == "plant":
            return s["steps"], time.monotonic()
    fail(f"no plant in {status}")


class Session:
    def __init__(self, ws):
        self.ws = ws
        self.channels = {}
        self.services = {}
        self.statuses = []
        self.parameters = {}
        self.subscriptions = {}
        self.messages = {}
        self.responses = {}
        self.failures = {}

    async def pump_until(self, done, what):
        """Reads and files messages until done() holds, for at most TIMEOUT."""
        deadline = time.monotonic() + TIMEOUT
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                fail(f"timed out waiting for {what}")
            try:
                raw = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except asyncio.TimeoutError:
                fail(f"timed out waiting for {what}")
            self.file(raw)

    def file(self, raw):
        if isinstance(raw, str):
            m = json.loads(raw)
            op = m.get("op")
            if op == "advertise":
                for c in m["channels"]:
                    self.channels[c["topic"]] = c
            elif op == "advertiseServices":
                for s in m["services"]:
                    self.services[s["name"]] = s
            elif op == "status":
                self.statuses.append(m)
            elif op == "parameterValues":
                for p in m["parameters"]:
                    self.parameters[p["name"]] = p.get("value")
                self.parameters.setdefault("_ids", []).append(m.get("id"))
            elif op == "serviceCallFailure":
                self.failures[m["callId"]] = m["message"]
            elif op == "serverInfo":
                self.server_info = m
            return
        opcode = raw[0]
        if opcode == 1:  # MessageData: subscription id, receive time, payload
            sub, _ = struct.unpack_from("<IQ", raw, 1)
            topic = self.subscriptions.get(sub)
            payload = raw[13:]
            if self.channels[topic]["encoding"] == "json":
                payload = json.loads(payload)
            self.messages.setdefault(topic, []).append(payload)
        elif opcode == 3:  # ServiceCallResponse: service, call, encoding, payload
            _, call, n = struct.unpack_from("<III", raw, 1)
            self.responses[call] = raw[13 + n :]

    async def send(self, message):
        await self.ws.send(json.dumps(message))

    async def set_parameter(self, name, value, request_id):
        await self.send(
            {"op": "setParameters", "parameters": [{"name": name, "value": value}], "id": request_id}
        )
        await self.pump_until(lambda: request_id in self.parameters.get("_ids", []), f"reply {request_id}")

    async def call(self, service, call_id, request):
        s = self.services[service]
        encoding = b"json"
        payload = json.dumps(request).encode()
        await self.ws.send(
            struct.pack("<BIII", 2, s["id"], call_id, len(encoding)) + encoding + payload
        )
        await self.pump_until(
            lambda: call_id in self.responses or call_id in self.failures, f"{service} reply"
        )
        if call_id in self.failures:
            fail(f"{service} failed: {self.failures[call_id]}")
        return json.loads(self.responses[call_id])


async def main():
    result = {}
    async with websockets.connect(
        WS_URL, subprotocols=["foxglove.sdk.v1"], max_queue=16, open_timeout=TIMEOUT
    ) as ws:
        if ws.subprotocol != "foxglove.sdk.v1":
            fail(f"negotiated {ws.subprotocol!r}")
        s = Session(ws)
        truth = f"panto/{ROBOT}/plant/truth"
        error = f"panto/{ROBOT}/view/error"
        await s.pump_until(
            lambda: hasattr(s, "server_info")
            and truth in s.channels
            and error in s.channels
            and "circle" in s.services,
            "serverInfo, the channels and the services",
        )
        result["server"] = s.server_info["name"]
        result["channels"] = sorted(s.channels)
        if s.channels[truth]["schemaName"] != "panto.Truth" or s.channels[truth]["encoding"] != "json":
            fail(f"truth channel as advertised: {s.channels[truth]}")
        if "Parameters" not in s.server_info.get("capabilities", []) and "parameters" not in s.server_info.get("capabilities", []):
            fail(f"no parameters capability: {s.server_info}")

        # The gains as parameters; a safe change and an unsafe one.
        await s.send({"op": "getParameters", "parameterNames": [], "id": "get"})
        await s.pump_until(lambda: "get" in s.parameters.get("_ids", []), "the parameters")
        kp = s.parameters["kp_per_s2"]
        new_kp = round(kp * 0.9, 1)
        await s.set_parameter("kp_per_s2", new_kp, "safe")
        if abs(s.parameters["kp_per_s2"] - new_kp) > 1e-6:
            fail(f"kp_per_s2 set to {new_kp}, reads {s.parameters['kp_per_s2']}")
        result["kp_per_s2"] = new_kp
        errors_before = sum(1 for m in s.statuses if m["level"] == 2)
        await s.set_parameter("kp_per_s2", new_kp * 1000.0, "unsafe")
        await s.pump_until(
            lambda: sum(1 for m in s.statuses if m["level"] == 2) > errors_before,
            "the error status of the unsafe gain",
        )
        refusal = [m for m in s.statuses if m["level"] == 2][-1]["message"]
        if "kp_per_s2" not in refusal or abs(s.parameters["kp_per_s2"] - new_kp) > 1e-6:
            fail(f"the unsafe gain: status {refusal!r}, kp reads {s.parameters['kp_per_s2']}")
        result["refused"] = refusal

        # A circle through the service, then the robot watched moving.
        reply = await s.call("circle", 1, {"radius_m": 50e-6, "turns": 2.0})
        if reply.get("accepted") is not True:
            fail(f"circle: {reply}")
        subs = [(1, truth), (2, error)]
        for sub, topic in subs:
            s.subscriptions[sub] = topic
        await s.send(
            {
                "op": "subscribe",
                "subscriptions": [{"id": sub, "channelId": s.channels[t]["id"]} for sub, t in subs],
            }
        )
        await s.pump_until(
            lambda: all(len(s.messages.get(t, [])) >= 100 for _, t in subs), "100 messages of truth and error"
        )
        for _, topic in subs:
            seqs = [m["header"]["seq"] for m in s.messages[topic]]
            if any(b <= a for a, b in zip(seqs, seqs[1:])):
                fail(f"{topic}: step index not increasing: {seqs[:20]}...")
            result[topic] = {"messages": len(seqs), "first_seq": seqs[0], "last_seq": seqs[-1]}
        xs = [m["position_m"][0] for m in s.messages[truth]]
        ys = [m["position_m"][1] for m in s.messages[truth]]
        moved_um = max(max(xs) - min(xs), max(ys) - min(ys)) * 1e6
        if moved_um < 10.0:
            fail(f"the robot moved {moved_um:.1f} µm over {len(xs)} truth messages")
        result["moved_um"] = moved_um
        norms = [m["norm_um"] for m in s.messages[error]]
        result["error_um_max"] = max(norms)

        # The plant's rate while the viewer reads everything it is sent...
        async def read_all():
            while True:
                s.file(await ws.recv())

        reader = asyncio.create_task(read_all())
        steps0, t0 = await asyncio.to_thread(plant_steps)
        await asyncio.sleep(READING_S)
        steps1, t1 = await asyncio.to_thread(plant_steps)
        reader.cancel()
        result["reading_rate_hz"] = (steps1 - steps0) / (t1 - t0)
        # ...and while it stops reading, subscribed to every channel: its socket fills, the
        # server drops its frames.
        rest = [(10 + i, t) for i, t in enumerate(sorted(s.channels)) if t not in (truth, error)]
        for sub, topic in rest:
            s.subscriptions[sub] = topic
        await s.send(
            {
                "op": "subscribe",
                "subscriptions": [{"id": sub, "channelId": s.channels[t]["id"]} for sub, t in rest],
            }
        )
        last_seq = s.messages[truth][-1]["header"]["seq"]
        steps0, t0 = await asyncio.to_thread(plant_steps)
        await asyncio.sleep(STALL_S)
        steps1, t1 = await asyncio.to_thread(plant_steps)
        result["stalled_rate_hz"] = (steps1 - steps0) / (t1 - t0)
        # Reading again works, up to the plant's present; what the viewer missed shows as
        # steps never received in between.
        before = len(s.messages[truth])
        await s.pump_until(
            lambda: len(s.messages[truth]) > before and s.messages[truth][-1]["header"]["seq"] >= steps1,
            "truth after the stall, up to the step the plant was at",
        )
        seqs = [m["header"]["seq"] for m in s.messages[truth][before:]]
        result["stall_missed_steps"] = (seqs[-1] - last_seq) - len(seqs)
    print(json.dumps(result))


asyncio.run(main())
