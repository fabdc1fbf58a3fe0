"""./eha.sh report: figures, loop timing and metrics of a recorded bag (tools/report.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools import report


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    report.add_arguments(sub.add_parser("report", help="figures, loop timing and metrics of a recorded bag"))


def main(args: argparse.Namespace) -> int:
    """The report; the exit code."""
    return report.run_cli(args)
