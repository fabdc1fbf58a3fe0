"""./eha.sh's subcommands, one module each: `add_parser(subparsers)` declares its options, `main(args)` runs it.

A module with `OWN_PARSER = True` (rig) gets the command line after its name instead of parsed options.
"""
from __future__ import annotations

from eha_control.tools.commands import (
    bench,
    cases,
    identify,
    live,
    param,
    replay,
    report,
    rig,
    robustness,
    run,
    topic,
    tune,
)

__all__ = ["COMMANDS", "bench", "cases", "identify", "live", "param", "replay", "report", "rig", "robustness",
           "run", "topic", "tune"]

# name -> module, in the order ./eha.sh's help and its "invalid choice" line list them
COMMANDS = {"run": run, "rig": rig, "cases": cases, "report": report, "replay": replay, "bench": bench,
            "robustness": robustness, "tune": tune, "param": param, "topic": topic, "live": live, "identify": identify}
