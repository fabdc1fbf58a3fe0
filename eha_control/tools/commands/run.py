"""./eha.sh run: the node graph, one process per node (or the composed chain), recorded into a bag."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.control.paper_cases import CASES
from eha_control.tools.errors import port_number, positive_float


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    r = sub.add_parser("run", help="start the node graph")
    r.add_argument("--case", default="4", choices=CASES)
    r.add_argument("--duration", type=positive_float, default=6.0, help="simulated run length [s]")
    r.add_argument("--record", default="")
    r.add_argument("--params", default=None)
    r.add_argument("--mode", default="sim", choices=("sim", "can"))
    r.add_argument("--log-level", default="warn", choices=("debug", "info", "warn", "error"),
                   help="the nodes' log level (their logs: <bag>.d/<node>.log)")
    r.add_argument("--compose", action="store_true",
                   help="the plant (or CAN bridge), DOB and controller in one process: chain_node (docs/design.md)")
    r.add_argument("--live", action="store_true", help="also serve the run to Foxglove (live_node, WebSocket)")
    r.add_argument("--live-port", type=port_number, default=8765, help="--live: the WebSocket port")
    r.add_argument("--live-host", default="127.0.0.1", help="--live: the address to bind (default: this machine only)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--lockstep", action="store_true", default=True)
    g.add_argument("--realtime", action="store_true")
    r.add_argument("--can-interface", default=None, help="python-can interface (default: can_bridge_node params)")
    r.add_argument("--can-channel", default=None, help="CAN channel (default: can_bridge_node params)")
    r.add_argument("--with-emulator", action="store_true", help="--mode can: also start rig_emulator on the bus")


def main(args: argparse.Namespace) -> int:
    """Run the graph (tools/graph.py); the exit code."""
    from eha_control.tools.graph import run_graph

    return run_graph(args)
