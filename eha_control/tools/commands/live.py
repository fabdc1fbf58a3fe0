"""./eha.sh live: live_node alone, serving a running graph (or a replay) to Foxglove over a WebSocket."""
from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from eha_control.tools.errors import port_number


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    lv = sub.add_parser("live", help="serve a running graph (or a replay) to Foxglove over a WebSocket")
    lv.add_argument("--port", type=port_number, default=8765)
    lv.add_argument("--host", default="127.0.0.1", help="the address to bind (default: this machine only)")


def main(args: argparse.Namespace) -> int:
    """live_node alone, on the running graph's domain (it replaces this process: Ctrl-C reaches it)."""
    from eha_control.tools import registry
    from eha_control.tools.executables import node_command

    print(f"eha.sh live: {registry.use_running_graph()}", file=sys.stderr, flush=True)
    cmd = [*node_command("live_node"), "--ros-args", "-p", f"port:={args.port}", "-p", f"host:={args.host}"]
    os.execvpe(cmd[0], cmd, os.environ)
    return 1  # not reached
