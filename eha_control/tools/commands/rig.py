"""./eha.sh rig: the rig emulator on a CAN bus; it parses its own options (eha_sim/rig_emulator.py)."""
from __future__ import annotations

from typing import Any

OWN_PARSER = True  # main() takes the command line after `rig`, not a parsed namespace


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    sub.add_parser("rig", help="run the rig emulator on a CAN bus (rig --help for its options)", add_help=False)


def main(argv: list[str]) -> int:
    """The emulator on the command line after `rig`; the exit code."""
    from eha_sim.rig_emulator import main as rig_main

    return rig_main(argv)
