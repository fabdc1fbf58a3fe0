"""./eha.sh robustness: the offline closed loop over plant-vs-model variants (tools/robustness.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import positive_float, positive_int


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    r = sub.add_parser("robustness", help="the offline closed loop over plant-vs-model variants (parallel jobs)")
    r.add_argument("--cases", default="4,pi", help="comma-separated cases (1, 2, 3, 4, pi)")
    r.add_argument("--variants", default=None, help="variant file (default: config/robustness.yaml)")
    r.add_argument("--duration", type=positive_float, default=6.0, help="simulated time per job [s]")
    r.add_argument("--jobs", type=positive_int, default=None, help="parallel jobs (default: one per core)")
    r.add_argument("--params", default=None, help="parameter overlay: the model (and gains) under test")
    r.add_argument("--out", default="out/robustness")


def main(args: argparse.Namespace) -> int:
    """The variants' table and heat map; the exit code."""
    from eha_control.tools.robustness import run_cli

    return run_cli(args)
