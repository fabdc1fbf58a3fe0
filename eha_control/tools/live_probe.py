"""A Foxglove WebSocket client for checking a live view without the app: subscribes to every advertised
channel for a while and prints, as JSON, how many messages each topic delivered.

    python -m eha_control.tools.live_probe [--port 8765] [--host 127.0.0.1] [--duration 60]
"""
from __future__ import annotations

import json
import sys
import time

from websockets.sync.client import connect
from websockets.typing import Subprotocol

# what foxglove-sdk's server speaks (the foxglove.websocket.v1 ops, renamed)
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
OP_MESSAGE_DATA = 0x01  # binary: opcode u8, subscription id u32, log time u64, payload


def probe(host: str, port: int, duration: float) -> dict[str, int]:
    """Messages received per topic within `duration` seconds (connection retried until then)."""
    t_end = time.monotonic() + duration
    while True:
        try:
            ws = connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5)
            break
        except OSError:
            if time.monotonic() > t_end:
                raise SystemExit(f"live_probe: no live view on ws://{host}:{port}") from None
            time.sleep(0.2)
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}  # subscription id (= channel id) -> topic
    with ws:
        while time.monotonic() < t_end:
            try:
                msg = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    topics.update({c["id"]: c["topic"] for c in m["channels"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in m["channels"]]}))
            elif msg and msg[0] == OP_MESSAGE_DATA:
                topic = topics.get(int.from_bytes(msg[1:5], "little"), "?")
                counts[topic] = counts.get(topic, 0) + 1
    return counts


def main(argv: list[str] | None = None) -> int:
    from eha_control.tools.errors import OneLineParser, port_number, positive_float

    ap = OneLineParser(prog="live_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=port_number, default=8765)
    ap.add_argument("--duration", type=positive_float, default=60.0, help="how long to listen [s]")
    args = ap.parse_args(argv)
    print(json.dumps(probe(args.host, args.port, args.duration)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
