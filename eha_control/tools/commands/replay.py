"""./eha.sh replay: play a bag on the ROS graph (nodes/replay_node.py), or --rerun the DOB and controller
over it offline (tools/replay.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import positive_float


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    pl = sub.add_parser("replay", help="play a bag on the ROS graph, or re-run the DOB and controller over it")
    pl.add_argument("bag", help="MCAP bag in the eha_control contract")
    pl.add_argument("--rate", type=positive_float, default=1.0, help="playback speed factor")
    pl.add_argument("--topics", default="", help="comma-separated topics to play (default: all)")
    pl.add_argument("--no-clock", action="store_true", help="do not publish /clock from the log times")
    pl.add_argument("--start-delay", type=float, default=0.5, help="wait this long for discovery [s]")
    pl.add_argument("--wait-for-subscribers", type=int, default=0,
                    help="wait until every replayed topic has this many subscribers")
    pl.add_argument("--rerun", action="store_true", help="open-loop re-run of the DOB and controller (no ROS graph)")
    pl.add_argument("--params", default=None, help="--rerun: parameter overlay (ROS params YAML) over the bag's")
    pl.add_argument("--record", default="", help="--rerun: output bag (default: <bag>-rerun.mcap)")


def main(args: argparse.Namespace) -> int:
    """The re-run (no ROS) or the playback; the exit code."""
    if args.rerun:
        from eha_control.tools.replay import rerun_cli

        return rerun_cli(args)
    from eha_control.nodes.replay_node import play_cli

    return play_cli(args)
