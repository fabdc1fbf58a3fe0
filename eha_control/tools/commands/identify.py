"""./eha.sh identify: fit the model (7) and the load (6) to a bag (tools/identify.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools import identify


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    identify.add_arguments(sub.add_parser("identify", help="fit the model (7) and the load (6) to a bag; "
                                                           "writes a model overlay and a fit figure"))


def main(args: argparse.Namespace) -> int:
    """The fit, its overlay and figure; the exit code."""
    return identify.run_cli(args)
