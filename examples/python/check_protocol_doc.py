"""Decodes every golden-byte example of docs/protocol.md with panto_codec and checks it gives
the document's JSON view of the same value, and that encoding that value gives the bytes
again: the document, the Rust code (which generated it) and this second implementation agree.

    python3 examples/python/check_protocol_doc.py docs/protocol.md
"""

import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import panto_codec  # noqa: E402

EXAMPLE = re.compile(
    r"^### (\w+)\n.*?Whole \((\d+) bytes\):\n\n```text\n([0-9a-f]*)\n```\n\nJSON view:\n\n```json\n(.*?)\n```",
    re.S | re.M,
)


def main(path):
    doc = Path(path).read_text()
    found = EXAMPLE.findall(doc)
    names = [name for name, _, _, _ in found]
    if names != panto_codec.MESSAGES:
        sys.exit(f"the document's messages {names} are not the codec's {panto_codec.MESSAGES}")
    for name, length, hexed, shown in found:
        data = bytes.fromhex(hexed)
        if len(data) != int(length):
            sys.exit(f"{name}: {len(data)} bytes, the document says {length}")
        decoded = panto_codec.decode(name, data)
        wanted = json.loads(shown)
        if decoded != wanted:
            sys.exit(f"{name}: decoded {decoded}\n  the document shows {wanted}")
        again = panto_codec.encode(name, decoded)
        if again != data:
            sys.exit(f"{name}: encoded back as {again.hex()}, not {hexed}")
    # What a decoder must refuse.
    sensors = bytes.fromhex(found[0][2])
    for bad, why in [
        (sensors + b"\x00", "trailing"),
        (sensors[:-3], "truncated"),
        (b"\x04" + sensors[1:], "protocol version 4"),
    ]:
        try:
            panto_codec.decode("Sensors", bad)
        except panto_codec.DecodeError as e:
            if why not in str(e):
                sys.exit(f"refused, but not for {why}: {e}")
        else:
            sys.exit(f"accepted {why} bytes")
    print(f"{len(found)} messages: decoded as documented and encoded back byte for byte")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/protocol.md")
