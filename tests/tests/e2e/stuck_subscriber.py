"""A dashboard that stops reading: subscribes to panto/<robot>/** through the router with a
16-deep FIFO, prints `subscribed`, reads nothing for STALL seconds, then drains for 2 s and
counts, per stream, the samples it missed (gaps in the step index). Prints one JSON object."""
import json
import sys
import time

import zenoh

endpoint, stall_s = sys.argv[1], float(sys.argv[2])


def varint(data, at):
    value = shift = 0
    while True:
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, at


def header_seq(payload):
    # postcard Header: version (u16), epoch (u32), seq (u64), each a varint.
    at = 0
    _, at = varint(payload, at)
    epoch, at = varint(payload, at)
    seq, _ = varint(payload, at)
    return epoch, seq


conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("panto/r0/**", zenoh.handlers.FifoChannel(16))
    print("subscribed", flush=True)
    time.sleep(stall_s)
    streams = ("plant/sensors", "plant/truth", "controller/command", "observer/estimate")
    seqs = {name: [] for name in streams}
    samples = 0
    until = time.monotonic() + 2.0
    while time.monotonic() < until:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.0005)
            continue
        samples += 1
        name = str(sample.key_expr).removeprefix("panto/r0/")
        if name in seqs:
            seqs[name].append(header_seq(sample.payload.to_bytes()))

    def missed(run):
        return sum(b[1] - a[1] - 1 for a, b in zip(run, run[1:]) if a[0] == b[0] and b[1] > a[1] + 1)

    print(json.dumps({
        "samples": samples,
        "received": {name: len(run) for name, run in seqs.items()},
        "missed": {name: missed(run) for name, run in seqs.items()},
    }))
