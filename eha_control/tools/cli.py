"""./eha.sh's Python subcommands: parse the command line, hand it to the tool; bad input is one line and exit 2."""
from __future__ import annotations

import sys

from eha_control.config import ConfigError
from eha_control.tools import bench, graph, param, report, robustness, topic
from eha_control.tools.errors import OneLineParser, port_number, positive_float


def main(argv: list[str] | None = None) -> int:
    """./eha.sh's Python subcommands; a bad parameters file or bag is one line on stderr and exit 2."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        return dispatch(argv)
    except ConfigError as exc:
        print(f"eha.sh {argv[0] if argv else ''}: {exc}", file=sys.stderr)
        return 2


def dispatch(argv: list[str]) -> int:
    ap = OneLineParser(prog="eha.sh")
    sub = ap.add_subparsers(dest="cmd", required=True)
    graph.add_parser(sub)
    sub.add_parser("rig", help="run the rig emulator on a CAN bus (rig --help for its options)", add_help=False)
    c = sub.add_parser("cases", help="offline paper cases, bags, metrics and figures")
    c.add_argument("--out", default="out/cases")
    c.add_argument("--rate", type=positive_float, default=1000.0)
    c.add_argument("--duration", type=positive_float, default=6.0)
    c.add_argument("--params", default=None)
    report.add_arguments(sub.add_parser("report", help="figures, loop timing and metrics of a recorded bag"))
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
    bench.add_parser(sub)
    robustness.add_parser(sub)
    param.add_parser(sub)
    topic.add_parser(sub)
    lv = sub.add_parser("live", help="serve a running graph (or a replay) to Foxglove over a WebSocket")
    lv.add_argument("--port", type=port_number, default=8765)
    lv.add_argument("--host", default="127.0.0.1", help="the address to bind (default: this machine only)")
    from eha_control.tools import identify

    identify.add_arguments(sub.add_parser("identify", help="fit the model (7) and the load (6) to a bag; "
                                                           "writes a model overlay and a fit figure"))
    if argv[:1] == ["rig"]:
        from eha_sim.rig_emulator import main as rig_main

        return rig_main(argv[1:])
    args = ap.parse_args(argv)
    if args.cmd == "run":
        return graph.run_graph(args)
    if args.cmd == "cases":
        from eha_control.tools.cases import run_cases

        return run_cases(args)
    if args.cmd == "report":
        return report.run_cli(args)
    if args.cmd == "replay":
        if args.rerun:
            from eha_control.tools.replay import rerun_cli

            return rerun_cli(args)
        from eha_control.nodes.replay_node import play_cli

        return play_cli(args)
    if args.cmd == "bench":
        try:
            return bench.run_bench(args)
        except RuntimeError as exc:  # a run of the bench failed: which one and why, in one line
            print(f"eha.sh bench: {exc}", file=sys.stderr)
            return 1
    if args.cmd == "robustness":
        return robustness.run_cli(args)
    if args.cmd == "identify":
        return identify.run_cli(args)
    if args.cmd == "param":
        return param.run_cli(args)
    if args.cmd == "topic":
        return topic.run_cli(args)
    if args.cmd == "live":
        return live(args)
    print(f"eha.sh: '{args.cmd}' is not implemented yet", file=sys.stderr)
    return 2


def live(args) -> int:
    """live_node alone, on the running graph's domain (it replaces this process: Ctrl-C reaches it)."""
    import os

    from eha_control.tools import registry
    from eha_control.tools.executables import node_command

    print(f"eha.sh live: {registry.use_running_graph()}", file=sys.stderr, flush=True)
    cmd = node_command("live_node") + ["--ros-args", "-p", f"port:={args.port}", "-p", f"host:={args.host}"]
    os.execvpe(cmd[0], cmd, os.environ)
    return 1  # not reached


if __name__ == "__main__":
    raise SystemExit(main())
