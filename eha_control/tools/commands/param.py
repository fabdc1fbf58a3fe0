"""./eha.sh param: a running node's parameters, list | get | set | dump | load (tools/param.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import positive_float
from eha_control.tools.remote import DEFAULT_WAIT_S


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    p = sub.add_parser("param", help="list, get, set, dump or load a running node's parameters")
    p.add_argument("action", choices=("list", "get", "set", "dump", "load"))
    p.add_argument("node", help="node name, e.g. controller_node")
    p.add_argument("name", nargs="?", default="", help="parameter (get, set), output file (dump), params file (load)")
    p.add_argument("value", nargs="?", default=None, help="set: the value, as in a params file")
    p.add_argument("--wait", type=positive_float, default=DEFAULT_WAIT_S,
                   help="how long to wait for the node and its answer [s]")


def main(args: argparse.Namespace) -> int:
    """The action on the node; the exit code."""
    from eha_control.tools.param import run_cli

    return run_cli(args)
