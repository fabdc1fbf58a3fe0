"""./eha.sh cases: the paper's cases offline (no ROS graph): bags, metrics and figures (tools/cases.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import positive_float


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    c = sub.add_parser("cases", help="offline paper cases, bags, metrics and figures")
    c.add_argument("--out", default="out/cases")
    c.add_argument("--rate", type=positive_float, default=1000.0)
    c.add_argument("--duration", type=positive_float, default=6.0)
    c.add_argument("--params", default=None)


def main(args: argparse.Namespace) -> int:
    """The cases; the exit code."""
    from eha_control.tools.cases import run_cases

    return run_cases(args)
