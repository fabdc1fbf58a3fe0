"""./eha.sh bench: loop timing, latency and cost against same-run baselines (tools/bench.py)."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from eha_control.tools.errors import nonnegative_int, positive_float, positive_int


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    b = sub.add_parser("bench", help="loop quality and cost against same-run baselines")
    b.add_argument("--json", default="out/bench/bench.json")
    b.add_argument("--duration", type=positive_float, default=10.0, help="realtime graph and baseline loops [s]")
    b.add_argument("--lockstep-duration", type=positive_float, default=6.0)
    b.add_argument("--params", default=None)
    b.add_argument("--faults", type=positive_int, default=20,
                   help="process stops per fault run (controller stopped, then plant stopped)")
    b.add_argument("--can-kills", type=nonnegative_int, default=5,
                   help="SIGKILLs of the composed chain on CAN, each in a run of its own (root: a network namespace)")
    b.add_argument("--can-ab", type=nonnegative_int, default=2,
                   help="rounds of Case 4 and PI + FF over CAN, composed, with the rig emulator, alternated "
                        "(root: a network namespace; each run's figures in can_ab.json)")
    b.add_argument("--can-ab-hog", type=nonnegative_int, default=0,
                   help="as --can-ab, beside one CPU hog at nice 0")
    b.add_argument("--can-ab-duration", type=positive_float, default=10.0,
                   help="each CAN A/B run [s] (>= 4: the figures start 2 s in)")
    b.add_argument("--rounds", type=positive_int, default=2,
                   help="realtime and lockstep runs of each of the separate and the composed graph, alternated")
    b.add_argument("--keep", default="", help="keep the runs' bags and logs in this directory")
    b.add_argument("--profile", action="store_true", help="an extra realtime run with py-spy profiles of the nodes")
    b.add_argument("--loaded-baselines", action="store_true",
                   help="an extra realtime run with both baselines running beside the graph (same noise)")


def main(args: argparse.Namespace) -> int:
    """The bench; a run of it that failed is one line (which one and why) and exit 1."""
    from eha_control.tools.bench import run_bench

    try:
        return run_bench(args)
    except RuntimeError as exc:  # a run of the bench failed: which one and why, in one line
        print(f"eha.sh bench: {exc}", file=sys.stderr)
        return 1
