"""./eha.sh topic: the running graph's topics, list | hz TOPIC | echo TOPIC (tools/topic.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import positive_float, positive_int
from eha_control.tools.remote import DEFAULT_WAIT_S


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    p = sub.add_parser("topic", help="list the running graph's topics, a topic's rate (hz) or messages (echo)")
    p.add_argument("action", choices=("list", "hz", "echo"))
    p.add_argument("topic", nargs="?", default="")
    p.add_argument("--window", type=positive_int, default=1000, help="hz: messages the rate is taken over")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="hz: stop this long after the first message [s]")
    p.add_argument("--count", type=positive_int, default=0, help="echo: stop after this many messages")
    p.add_argument("--wait", type=positive_float, default=DEFAULT_WAIT_S, help="how long to wait for the topic [s]")


def main(args: argparse.Namespace) -> int:
    """The action on the topic; the exit code."""
    from eha_control.tools.topic import run_cli

    return run_cli(args)
