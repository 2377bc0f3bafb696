"""The readiness contract as a user script meets it: start `pantograph up`, wait for its first
line (the ready line), and at once ask the observer's estimate with a standard eclipse-zenoh
client and command a circle with the CLI; COUNT times in a row. Prints one JSON object."""
import json
import subprocess
import sys
import time

import zenoh

pantograph, config, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
cycles = []
for i in range(count):
    started = time.monotonic()
    up = subprocess.Popen(
        [pantograph, "up", "--config", config],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    cycle = {"cycle": i}
    try:
        line = up.stdout.readline()
        cycle["ready_s"] = round(time.monotonic() - started, 3)
        if " listening on " not in line:
            cycle["error"] = f"no ready line: {line!r}"
            cycles.append(cycle)
            break
        endpoint = line.split(" listening on ")[1].split()[0]
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        asked = time.monotonic()
        with zenoh.open(conf) as session:
            replies = list(session.get("panto/r0/observer/estimate", timeout=3.0))
        cycle["get_s"] = round(time.monotonic() - asked, 3)
        cycle["estimate"] = sum(1 for r in replies if r.ok is not None)
        cycle["errors"] = [r.err.payload.to_string() for r in replies if r.err is not None]
        circle = subprocess.run(
            [pantograph, "circle", "--connect", endpoint, "--diameter", "100um"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        cycle["circle"] = circle.returncode == 0 and "circle accepted" in circle.stdout
        if not cycle["circle"]:
            cycle["error"] = circle.stderr.strip()
    finally:
        up.terminate()
        up.wait(timeout=10)
    cycles.append(cycle)
print(json.dumps({"cycles": cycles}))
