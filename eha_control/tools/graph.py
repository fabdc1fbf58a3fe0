"""./eha.sh run: the node graph as separate processes, stopped cleanly, with its summary."""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eha_control.config import load_params, write_params
from eha_control.control.paper_cases import case_params
from eha_control.param_specs import CHAIN_SOURCES, check_members
from eha_control.tools import can_run, registry
from eha_control.tools.executables import node_command

GRAPH = ("recorder_node", "dob_node", "controller_node", "reference_node", "plant_node")
CHAIN = "chain_node"  # --compose: the source, DOB and controller (and reference) in one process (nodes/chain_node.py)
STOP_TIMEOUT_S = 10.0


def compose(params: dict[str, dict[str, Any]], nodes: tuple[str, ...], run_dir: Path,
            lockstep: bool, bag: Path | None = None) -> tuple[str, ...]:
    """The graph `nodes` with chain_node holding its `members` (params; the source is the mode's: plant_node,
    or can_bridge_node in place of it). ValueError: the members are not a chain.

    One process shares one command line, where a plain `-p` reaches every member: what start_graph gives
    each node with `-p` (its summary file; use_sim_time in lockstep) goes into the params file, per node.
    """
    source = "can_bridge_node" if "can_bridge_node" in nodes else "plant_node"
    members = [source if m in CHAIN_SOURCES else m for m in check_members(list(params[CHAIN]["members"]))]
    params[CHAIN]["members"] = members
    if source == "can_bridge_node":  # the scheduling can mode gives the DOB and the controller (can_run.prepare)
        params[CHAIN]["rt_priority"] = int(params[source]["chain_rt_priority"])
        params[CHAIN]["nice"] = int(params[source]["nice"])
    if "recorder_node" in members:  # what start_graph gives a recorder of its own with -p
        params["recorder_node"]["output"] = str(bag or run_dir.with_suffix(".mcap"))
        params["recorder_node"]["params_file"] = str(run_dir / "params.yaml")
    for exe in [*members, CHAIN]:
        params[exe]["summary_path"] = str(run_dir / f"{exe}.json")
        if lockstep and exe not in (*CHAIN_SOURCES, CHAIN, "recorder_node"):
            params[exe]["use_sim_time"] = True
    return (*tuple(n for n in nodes if n not in members), CHAIN)


def run_params(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    params = case_params(args.case, load_params(args.params))
    for node in ("plant_node", "dob_node", "controller_node", "reference_node", "recorder_node"):
        params[node]["lockstep"] = not args.realtime
    params["plant_node"]["duration"] = float(args.duration)
    # dob, controller, recorder; the reference takes the first state only in realtime (a restarted
    # plant must not wait for it) and hears /clock in lockstep: recorder, reference, and the
    # use_sim_time clocks of dob, controller and reference
    params["plant_node"]["min_state_subscribers"] = 3
    params["plant_node"]["min_clock_subscribers"] = 0 if args.realtime else 5
    params["plant_node"]["wait_for_recorder"] = True
    params["plant_node"]["wait_for_answers"] = True  # ... and DOB, controller, reference past their gates
    for node in ("dob_node", "controller_node", "reference_node"):  # their writers: the next node + the recorder
        params[node]["min_subscribers"] = 2
    return params


def start_graph(params_file: Path, run_dir: Path, bag: Path, lockstep: bool, extra_env: dict | None = None,
                nodes: tuple[str, ...] = GRAPH, log_level: str = "warn") -> dict[str, subprocess.Popen]:
    env = {**os.environ, **(extra_env or {})}
    procs: dict[str, subprocess.Popen] = {}
    for exe in nodes:
        ros_args = ["--ros-args", "--params-file", str(params_file), "--log-level", log_level]
        if exe != CHAIN:  # (its members' and its own are in the params file: compose())
            ros_args += ["-p", f"summary_path:={run_dir / (exe + '.json')}"]
        if exe == "recorder_node":
            ros_args += ["-p", f"output:={bag}", "-p", f"params_file:={params_file}"]
        if lockstep and exe not in ("plant_node", "recorder_node", CHAIN):
            ros_args += ["-p", "use_sim_time:=true"]
        log = open(run_dir / f"{exe}.log", "w")
        procs[exe] = subprocess.Popen(node_command(exe) + ros_args, env=env, stdout=log, stderr=subprocess.STDOUT)
    return procs


PLANT_STARTED = "graph ready, starting"  # plant_node's info line when its first sample goes out


def plant_started(run_dir: Path) -> bool:
    """The run's plant has started (its log, or the chain's that holds it, at info level, has PLANT_STARTED)."""
    logs = (run_dir / "plant_node.log", run_dir / f"{CHAIN}.log")
    return any(log.exists() and PLANT_STARTED in log.read_text() for log in logs)


def node_pid(run_dir: Path, exe: str) -> int | None:
    """The pid of the run's `exe`: its command line is the executable, then --ros-args with run_dir's files."""
    found = subprocess.run(["pgrep", "-f", f"{exe} --ros-args .*{run_dir}/"], capture_output=True,
                           text=True).stdout.split()
    return int(found[0]) if found else None


def stop(procs: dict[str, subprocess.Popen], names: tuple[str, ...]) -> None:
    for n in names:
        if n in procs and procs[n].poll() is None:
            procs[n].send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for n in names:
        if n not in procs:
            continue
        try:
            procs[n].wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"eha.sh: {n} did not stop on SIGINT; killing it", file=sys.stderr)
            procs[n].kill()
            procs[n].wait()


def _raise_interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-n:])
    except OSError:
        return ""


class RunError(Exception):
    """A run that cannot start: one line for the user and the exit code (2 bad input, 1 a failed start)."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class RunPlan:
    """What `./eha.sh run` starts: the bag, its run directory (params, logs, summaries) and the processes."""

    params: dict[str, dict[str, Any]]  # every node's parameters, as written to params_file
    bag: Path  # the recorded bag
    run_dir: Path  # <bag>.d: params.yaml, the node logs and summaries, summary.json
    params_file: Path  # run_dir / params.yaml
    nodes: tuple[str, ...]  # the executables started, one process each
    main_node: str  # the process whose end ends the run (plant_node, can_bridge_node or chain_node)
    lockstep: bool  # simulation time (else realtime)
    can_mode: bool  # the rig (or its emulator) on a CAN bus instead of the simulated plant


def _run_paths(args: argparse.Namespace) -> tuple[Path, Path]:
    """The bag (--record, or runs/case-<case>-<time>.mcap) and its run directory <bag>.d, created; RunError."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    bag = Path(args.record) if args.record else Path("runs") / f"case-{args.case}-{stamp}.mcap"
    if bag.is_dir():
        raise RunError(f"--record {bag} is a directory, not a bag file")
    run_dir = bag.with_suffix("")
    run_dir = run_dir.parent / (run_dir.name + ".d")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if bag.exists():
            bag.unlink()
    except OSError as exc:
        raise RunError(f"cannot write the run to {run_dir}: {exc.strerror or exc}") from None
    return bag, run_dir


def prepare(args: argparse.Namespace) -> RunPlan:
    """The run's parameters, bag, run directory and processes, the parameters written to <bag>.d/params.yaml.

    A bad --params file raises ConfigError before anything is created; any other bad input RunError."""
    can_mode = args.mode == "can"
    if can_mode:
        args.realtime = True  # a rig cannot be stepped: the CAN graph always runs in real time
    params = run_params(args)  # a bad --params file stops here, before anything is created
    bag, run_dir = _run_paths(args)
    if can_mode:
        reason = can_run.prepare(args, params)
        if reason:
            raise RunError(reason)
    main_node = "can_bridge_node" if can_mode else "plant_node"
    nodes = (can_run.graph(GRAPH) if can_mode else GRAPH) + (("live_node",) if args.live else ())
    lockstep = not args.realtime
    if args.compose:
        try:
            nodes, main_node = compose(params, nodes, run_dir, lockstep, bag), CHAIN
        except ValueError as exc:
            raise RunError(str(exc)) from None
    if args.live:
        params["live_node"]["port"] = int(args.live_port)
        params["live_node"]["host"] = str(args.live_host)
    pfile = run_dir / "params.yaml"
    write_params(params, pfile)
    return RunPlan(params, bag, run_dir, pfile, nodes, main_node, lockstep, can_mode)


def launch(args: argparse.Namespace, plan: RunPlan) -> tuple[dict[str, subprocess.Popen], Any]:
    """Start the rig emulator (CAN mode, if asked) and the node processes, announce the graph's domain and
    say where to reach it; (the processes by executable, the emulator or None). RunError if the emulator fails."""
    try:
        emulator = can_run.start_emulator(args, plan.params, plan.params_file, plan.run_dir) if plan.can_mode else None
    except RuntimeError as exc:
        raise RunError(str(exc), code=1) from None
    procs = start_graph(plan.params_file, plan.run_dir, plan.bag, plan.lockstep, nodes=plan.nodes,
                        log_level=args.log_level)
    registry.announce(plan.bag)
    print(f"graph on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}: ./eha.sh param, topic and live in "
          "another shell find it", flush=True)
    if args.live:
        scope = "this machine only" if args.live_host in ("127.0.0.1", "localhost", "::1") else \
            f"OPEN to every client that reaches {args.live_host}"
        print(f"live view: ws://{args.live_host}:{args.live_port}, {scope} (Foxglove: Open connection -> "
              "Foxglove WebSocket; layout config/foxglove_layout.json)", flush=True)
    return procs, emulator


def supervise(args: argparse.Namespace, plan: RunPlan, procs: dict[str, subprocess.Popen], emulator: Any,
              ) -> tuple[str, float]:
    """Wait until the main node ends, another process fails, the wall-time limit passes or the user stops the
    run; then stop every process (the recorder last) and the emulator. (Why it failed or "", wall time [s])."""
    # SIGINT (also when inherited ignored: a run started in the background of a script) and SIGTERM
    # stop the graph like Ctrl-C
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _raise_interrupt)
    t0 = time.monotonic()
    limit = args.duration * (30.0 if plan.lockstep else 1.0) + 30.0
    failed = ""
    try:
        while True:
            time.sleep(0.05)
            for n, p in procs.items():
                if p.poll() is not None and (n != plan.main_node or p.returncode != 0):
                    failed = f"{n} exited with code {p.returncode}"
                    break
            if failed or procs[plan.main_node].poll() is not None:
                break
            if time.monotonic() - t0 > limit:
                failed = f"timed out after {limit:.0f} s wall"
                break
    except KeyboardInterrupt:
        failed = "interrupted"
    wall = time.monotonic() - t0
    registry.withdraw()
    stop(procs, (plan.main_node, "controller_node", "dob_node", "reference_node", "live_node", CHAIN))
    # The recorder drains what DDS still holds for it (drain_quiet) before it closes the bag.
    stop(procs, ("recorder_node",))
    if plan.can_mode:
        can_run.stop_emulator(emulator)
    return failed, wall


def summarize(plan: RunPlan, procs: dict[str, subprocess.Popen], failed: str, wall: float) -> int:
    """Print why a run failed (with its log's tail), or its summary, written to <bag>.d/summary.json; the exit
    code: 1 failed, 3 a bag without everything that was published, 0 otherwise."""
    if failed:
        bad = failed.split()[0]
        print(f"eha.sh run: FAILED: {failed}", file=sys.stderr)
        if bad in procs:
            print(tail(plan.run_dir / f"{bad}.log"), file=sys.stderr)
        return 1
    summary = run_summary(plan.bag, plan.run_dir, wall)
    print_summary(summary)
    if plan.can_mode:
        summary["can"] = can_run.summary(plan.run_dir)
        can_run.print_summary(summary["can"])
    (plan.run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    missing = {t: n - summary["bag_counts"].get(t, 0) for t, n in summary["published"].items()
               if summary["bag_counts"].get(t, 0) < n}
    if missing:  # never silently: the bag is not the whole run
        print("eha.sh run: INCOMPLETE BAG: published but not recorded: "
              + ", ".join(f"{t} {k}" for t, k in sorted(missing.items())), file=sys.stderr)
        return 3
    return 0


def run_graph(args: argparse.Namespace) -> int:
    """./eha.sh run: prepare, launch, supervise and summarize the graph; the exit code (2 bad input, 1 failed,
    3 incomplete bag, 0 done)."""
    try:
        plan = prepare(args)
        procs, emulator = launch(args, plan)
    except RunError as exc:
        print(f"eha.sh run: {exc}", file=sys.stderr)
        return exc.code
    failed, wall = supervise(args, plan, procs, emulator)
    return summarize(plan, procs, failed, wall)


def run_summary(bag: Path, run_dir: Path, wall: float) -> dict[str, Any]:
    from eha_control.bag.mcap_io import read_bag_info
    from eha_control.bag.metrics import tracking_metrics

    info = read_bag_info(bag)
    m = tracking_metrics(bag)
    nodes = {}
    for f in run_dir.glob("*_node.json"):
        nodes[f.stem] = json.loads(f.read_text())
    ctl = nodes.get("controller_node", {}).get("loop", {})
    plant = nodes.get("plant_node") or nodes.get("can_bridge_node", {})
    sim_t = plant.get("sim_time_s", math.nan)
    loop_wall = plant.get("loop_wall_s", math.nan)
    return {"bag": str(bag), "wall_s": wall, "sim_time_s": sim_t, "loop_wall_s": loop_wall,
            "rtf": sim_t / loop_wall if loop_wall > 0 else math.nan,
            **m, "controller_loop": ctl, "latency": plant.get("latency", {}),
            "plant_rate_hz": plant.get("loop", {}).get("rate_hz", math.nan),
            "cpu_s": process_cpu_s(nodes.values()),
            "bag_counts": {t: v["count"] for t, v in info["topics"].items()},
            "published": {t: c for n in nodes.values() for t, c in n.get("published", {}).items()}}


def process_cpu_s(summaries: Any) -> float:
    """CPU time of the run's processes [s]: the nodes of one process (chain_node's) report it once each."""
    per_pid: dict[Any, float] = {}
    for i, n in enumerate(summaries):
        key = n.get("pid", f"node{i}")
        per_pid[key] = max(per_pid.get(key, 0.0), float(n.get("cpu_s", 0.0)))
    return sum(per_pid.values())


def print_summary(s: dict[str, Any]) -> None:
    loop = s["controller_loop"]
    print(f"run: {s['sim_time_s']:.3f} s simulated; loop {s['loop_wall_s']:.2f} s wall ({s['rtf']:.2f}x real time),"
          f" {s['wall_s']:.2f} s with start-up and shutdown")
    print(f"tracking error over {s['window']}: RMS {s['rms_err_mm']:.5f} mm, max {s['max_err_mm']:.5f} mm; "
          f"max |u| {s['max_abs_u_mA']:.3f} mA")
    g = {k: loop.get(k, math.nan) for k in ("rate_hz", "period_p50_ms", "period_p99_ms", "period_max_ms")}
    print(f"controller loop: {g['rate_hz']:.1f} Hz, period p50 {g['period_p50_ms']:.3f} / p99 {g['period_p99_ms']:.3f}"
          f" / max {g['period_max_ms']:.3f} ms; missed deadlines {loop.get('missed_deadlines', 0):.0f}")
    lat = s.get("latency") or {}
    if lat:
        print(f"latency state published -> valve current received: p50 {lat['latency_p50_ms']:.3f} / p99 "
              f"{lat['latency_p99_ms']:.3f} / max {lat['latency_max_ms']:.3f} ms ({lat['latency_count']:.0f} samples)")
    lost = {t: s["published"][t] - s["bag_counts"].get(t, 0) for t in s["published"]}
    print("messages published vs recorded: " + ", ".join(f"{t} {s['published'][t]}/{s['bag_counts'].get(t, 0)}"
                                                          for t in sorted(lost)))
    print(f"bag: {s['bag']}")
