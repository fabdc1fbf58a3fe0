"""./eha.sh bench: loop quality and cost, each figure against a baseline measured in the same run.

Figures (JSON keys; each has a `<key>_n` sample count):
- step_us_median: one controller + DOB step in CPython, on Case 4's recorded inputs [us]
- plant_rtf: simulated seconds per wall second of the plant integrator (substeps from config)
- bare_period_p99_ms: a bare Python DeadlineLoop, same wait strategy, no ROS [ms]
- naive_timer_period_p99_ms: an rclpy node with create_timer(period), rclpy.spin [ms]
- period_p99_ms: the controller's period, realtime, whole graph running [ms]
- latency_p99_ms: state published -> valve current received (plant side, across processes) [ms]
- lockstep_rtf: simulated / wall seconds of the lockstep graph
- recorder_lost: messages published but not in the bag, realtime and lockstep runs summed
- composed_*: the same figures of the composed chain (`run --compose`: plant, DOB and controller in
  chain_node), from runs alternated with the separate ones (`--rounds` of each; p99s and rates are the
  medians over the rounds); ratio_*_composed_vs_separate compare them, and lockstep_bit_exact is 1 when
  the composed lockstep run's states, d_hat and currents equal the separate run's bit for bit
- watchdog_reaction_p99_ms: the controller process stopped (SIGSTOP) -> the plant applies 0 mA, from the
  last command's send time, over `--faults` stops in a realtime graph of its own [ms]
- stale_reaction_p99_ms: the plant process stopped -> the controller commands 0 mA, from the last
  state's reception, over `--faults` stops in another realtime graph [ms]
- chain_kill_zero_p99_ms: the composed chain on CAN (bridge, DOB, controller; udp_multicast with the rig
  emulator in a network namespace of its own) SIGKILLed -> the VALVE_CMD frames on the bus settle at 0 mA,
  over `--can-kills` runs (root only: NaN with `chain_kill_skipped` saying why otherwise) [ms];
  chain_kill_unsafe counts the runs whose bus did not settle at 0 mA with the driver disabled
- wake_cpu_us_default / wake_cpu_us_held: CPU per period of a 1 kHz loop that only sleeps to
  absolute deadlines, before and after this process holds `cpu_dma_latency` (idle CPUs halting
  vs polling; docs/performance.md "Idle states") [us]; `system_cpu_dma_latency_us` is the bound in force
  before (another holder makes the first figure a polling one too; -1: not readable)
The baselines run alone right before the graph (the ratios' reference), each in a process of its
own with the controller's scheduling (its `nice` and `rt_priority`: SCHED_FIFO for every thread),
so the ratios compare loop designs, not scheduling classes. `--loaded-baselines` adds a realtime
run with both baselines beside the graph (`*_loaded_*` keys: the same machine noise for all
three); `--profile` adds a run under py-spy.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from eha_control.config import load_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.observer import make_estimator
from eha_control.control.paper_cases import case_params
from eha_control.model.eha import EHAParams
from eha_control.rt.loop import (
    CPU_DMA_LATENCY,
    DeadlineLoop,
    hold_cpu_dma_latency,
    set_nice,
    set_realtime_priority,
    set_timer_slack,
)
from eha_control.rt.stats import LoopStats, percentile
from eha_sim.plant import EHAPlant
from eha_sim.simulate import simulate

WAKE_PERIODS = 2000  # periods of the wake-cost loop at most (2 s at 1 kHz; fewer when --duration is shorter)
PROFILE_RATE_HZ = 500  # py-spy sampling rate [Hz]
BASELINE_START_S = 4.0  # concurrent baselines start this long after the graph (its start-up) [s]
PROFILED = ("plant_node", "controller_node", "dob_node", "recorder_node")
FAULT_STOP_S = 0.03  # a fault run's SIGSTOP: past every timeout (watchdog and state: 6 ms in config) [s]
FAULT_RECOVER_S = 0.3  # ... and the running time after each, for the graph to resume control [s]
FAULT_RUNS = {"controller_node": "watchdog_reaction", "plant_node": "stale_reaction"}  # victim: figure
FAULT_START_GUARD_S = 120.0  # a fault run's graph start: a hang guard, not a timing bound [s]


def wake_cost(period: float, n: int = WAKE_PERIODS) -> float:
    """CPU time [us] per period of a loop that does nothing but sleep to absolute deadlines."""
    t0, c0 = time.monotonic(), time.process_time()
    for k in range(1, n + 1):
        remaining = t0 + k * period - time.monotonic()
        if remaining > 0.0:
            time.sleep(remaining)
    return 1e6 * (time.process_time() - c0) / n


def read_cpu_dma_latency() -> float:
    """The idle-state bound in force [us] (-1 when the file cannot be read: it is root's)."""
    try:
        with open(CPU_DMA_LATENCY, "rb") as f:
            return float(struct.unpack("i", f.read(4))[0])
    except OSError:
        return -1.0


def bench_step(params: dict[str, dict[str, Any]], n_sim_s: float = 4.0) -> dict[str, float]:
    """Median/p99 time of est.update + ctl.step on the inputs of an offline Case 4 run."""
    p = case_params("4", params)
    tr = simulate(p, n_sim_s)
    dp, cp = p["dob_node"], p["controller_node"]
    dt = 1.0 / float(cp["rate_hz"])
    model, gains, _ = controller_gains(cp, dt)
    est = make_estimator(model, dp)
    ctl = TrackingController(model, gains, dt)
    refs = [(tr.x1d[i], tr.v1d[i], tr.a1d[i], 0.0) for i in range(len(tr.t))]
    clock = time.perf_counter_ns
    times = []
    for i in range(len(tr.t)):
        t0 = clock()
        d_hat = est.update(tr.x1[i], tr.x2[i], tr.x3[i], dt)
        ctl.step(refs[i], tr.x1[i], tr.x2[i], tr.x3[i], d_hat)
        times.append(clock() - t0)
    times.sort()
    return {"step_us_median": statistics.median(times) * 1e-3, "step_us_p99": percentile(times, 99) * 1e-3,
            "step_us_median_n": len(times)}


def bench_plant(params: dict[str, dict[str, Any]], sim_s: float = 2.0) -> dict[str, float]:
    """Plant integrator speed at the configured substeps (Case 4 plant, a 3 mA sine current)."""
    pp = case_params("4", params)["plant_node"]
    dt = 1.0 / float(pp["rate_hz"])
    plant = EHAPlant(EHAParams.from_dict(pp), int(pp["substeps"]))
    n = int(sim_s / dt)
    us = [3.0 * math.sin(2 * math.pi * k * dt) for k in range(n)]
    t0 = time.perf_counter()
    for u in us:
        plant.advance(u, dt)
    wall = time.perf_counter() - t0
    return {"plant_rtf": n * dt / wall, "plant_rtf_n": n, "plant_step_us": 1e6 * wall / n,
            "plant_substeps": int(pp["substeps"])}


def bare_loop(period: float, duration: float) -> LoopStats:
    """The nodes' DeadlineLoop with nothing to serve: what the wait strategy alone achieves."""
    set_timer_slack()
    stats = LoopStats(period)
    t_end = time.monotonic() + duration
    loop = DeadlineLoop(period, lambda now: stats.tick(now))
    loop.run(None, lambda: time.monotonic() < t_end)
    return stats


def naive_timer(period: float, duration: float) -> LoopStats:
    """An rclpy node with create_timer(period), spun by rclpy's default executor."""
    import rclpy

    stats = LoopStats(period)
    rclpy.init()
    try:
        node = rclpy.create_node("eha_bench_naive_timer")
        node.create_timer(period, lambda: stats.tick(time.monotonic()))
        t_end = time.monotonic() + duration
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.shutdown()
    return stats


def baseline_process(kind: str, period: float, duration: float, sched: tuple[int, int], out: Path,
                     tag: str = "") -> dict[str, float]:
    """Run a baseline loop in a process of its own (as a node would be), with the controller's
    (nice, rt_priority), and return its figures."""
    import subprocess

    path = out / f"baseline-{kind}{tag}.json"
    subprocess.run([sys.executable, "-m", "eha_control.tools.bench", kind, str(period), str(duration), str(sched[0]),
                    str(sched[1]), str(path)], check=True, timeout=duration + 60.0)
    return json.loads(path.read_text())


def baseline_main(argv: list[str]) -> int:
    """`python -m eha_control.tools.bench bare|naive_timer PERIOD DURATION NICE RT_PRIORITY OUT.json`."""
    kind, period, duration, path = argv[0], float(argv[1]), float(argv[2]), argv[5]
    set_nice(int(argv[3]))
    fifo = set_realtime_priority(int(argv[4])) == ""  # False: disabled or not permitted
    stats = bare_loop(period, duration) if kind == "bare" else naive_timer(period, duration)
    Path(path).write_text(json.dumps({**loop_figures(kind, stats), f"{kind}_fifo": float(fifo)}))
    return 0


def loop_figures(prefix: str, stats: LoopStats) -> dict[str, float]:
    s = stats.summary(lifetime=True)
    return {f"{prefix}_period_p50_ms": s["period_p50_ms"], f"{prefix}_period_p99_ms": s["period_p99_ms"],
            f"{prefix}_period_max_ms": s["period_max_ms"], f"{prefix}_rate_hz": s["rate_hz"],
            f"{prefix}_period_p99_ms_n": s["count"] - 1}


def graph_args(bag: Path, realtime: bool, duration: float, params: str | None,
               log_level: str = "warn", compose: bool = False) -> argparse.Namespace:
    """The arguments of `./eha.sh run --case 4` for one bench run."""
    return argparse.Namespace(case="4", duration=duration, record=str(bag), params=params, mode="sim",
                              realtime=realtime, lockstep=not realtime, can_interface="virtual", can_channel="eha",
                              log_level=log_level, live=False, compose=compose)


def graph_run(out: Path, realtime: bool, duration: float, params: str | None, compose: bool = False,
              tag: str = "") -> dict[str, Any]:
    """`./eha.sh run` (Case 4) into out/; returns its summary (the same dict the run prints)."""
    from eha_control.tools.graph import run_graph

    name = ("realtime" if realtime else "lockstep") + ("-composed" if compose else "") + tag
    bag = out / f"{name}.mcap"
    code = run_graph(graph_args(bag, realtime, duration, params, compose=compose))
    if code != 0:
        raise RuntimeError(f"graph run failed ({name}), exit {code}")
    return json.loads((bag.parent / (bag.stem + ".d") / "summary.json").read_text())


def realtime_figures(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Controller period, rate and latency of realtime runs: the medians over the runs of each run's figure."""

    def med(get: Any) -> float:
        return statistics.median(get(r) for r in runs)

    return {
        "period_p99_ms": med(lambda r: r["controller_loop"]["period_p99_ms"]),
        "period_p50_ms": med(lambda r: r["controller_loop"]["period_p50_ms"]),
        "period_max_ms": med(lambda r: r["controller_loop"]["period_max_ms"]),
        "controller_rate_hz": med(lambda r: r["controller_loop"]["rate_hz"]),
        "period_p99_ms_n": sum(r["controller_loop"]["count"] - 1 for r in runs),
        "controller_rate_hz_n": sum(r["controller_loop"]["count"] for r in runs),
        "missed_deadlines": sum(r["controller_loop"].get("missed_deadlines", math.nan) for r in runs),
        "latency_p99_ms": med(lambda r: r["latency"].get("latency_p99_ms", math.nan)),
        "latency_p50_ms": med(lambda r: r["latency"].get("latency_p50_ms", math.nan)),
        "latency_p99_ms_n": sum(r["latency"].get("latency_count", 0) for r in runs),
        "realtime_rms_err_mm": med(lambda r: r["rms_err_mm"]),
        "plant_rate_hz": med(lambda r: r.get("plant_rate_hz", math.nan)),
        "cpu_s_per_sim_s_realtime": med(lambda r: r.get("cpu_s", math.nan) / max(r["sim_time_s"], 1e-9)),
    }


def lockstep_figures(runs: list[dict[str, Any]], period: float) -> dict[str, float]:
    return {"lockstep_rtf": statistics.median(r["rtf"] for r in runs),
            "lockstep_rtf_n": sum(r["sim_time_s"] / period for r in runs),
            "lockstep_rms_err_mm": statistics.median(r["rms_err_mm"] for r in runs),
            "cpu_s_per_sim_s_lockstep": statistics.median(r.get("cpu_s", math.nan) / max(r["sim_time_s"], 1e-9)
                                                          for r in runs)}


def composed_figures(out: Path, args: argparse.Namespace, period: float) -> dict[str, Any]:
    """Separate and composed graphs, alternated: realtime then lockstep, `args.rounds` of each; the figures
    of both (the composed ones prefixed composed_), their ratios, and whether the lockstep runs are bit-exact."""
    from eha_control.bag.metrics import chain_rows

    runs: dict[tuple[bool, bool], list[dict[str, Any]]] = {}
    for realtime in (True, False):
        duration = args.duration if realtime else args.lockstep_duration
        for i in range(args.rounds):
            for compose in (False, True):
                runs.setdefault((realtime, compose), []).append(
                    graph_run(out, realtime, duration, args.params, compose, tag=f"-{i}"))
    res: dict[str, Any] = {**realtime_figures(runs[True, False]), **lockstep_figures(runs[False, False], period)}
    comp = {**realtime_figures(runs[True, True]), **lockstep_figures(runs[False, True], period)}
    res.update({f"composed_{k}": v for k, v in comp.items()})
    for key in ("latency_p99_ms", "latency_p50_ms", "cpu_s_per_sim_s_realtime", "cpu_s_per_sim_s_lockstep",
                "lockstep_rtf"):
        res[f"ratio_{key}_composed_vs_separate"] = comp[key] / res[key]
    res["recorder_lost"] = sum(lost(r) for rs in runs.values() for r in rs)
    res["recorder_lost_n"] = sum(sum(r["published"].values()) for rs in runs.values() for r in rs)
    a, b = (chain_rows(runs[False, c][0]["bag"]) for c in (False, True))
    res["lockstep_bit_exact"] = float(a == b)
    res["lockstep_bit_exact_n"] = sum(len(v) for v in a.values())
    return res


def profile_nodes(out: Path, nodes: tuple[str, ...], duration: float, rate: int = PROFILE_RATE_HZ) -> dict[str, str]:
    """py-spy flame graphs (SVG) and leaf-function tables of running node processes; {node: table}."""
    import shutil
    import subprocess

    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    procs = {}
    for n in nodes:
        pid = subprocess.run(["pgrep", "-f", f"bin/{n} "], capture_output=True, text=True).stdout.split()
        if not pid:
            continue
        procs[n] = subprocess.Popen(
            [spy, "record", "-p", pid[0], "-d", str(int(duration)), "-r", str(rate), "--nonblocking", "-f", "raw",
             "-o", str(out / f"profile-{n}.txt")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tables = {}
    for n, p in procs.items():
        p.wait(timeout=duration + 30)
        tables[n] = profile_table(out / f"profile-{n}.txt")
        (out / f"profile-{n}.md").write_text(tables[n])
    return tables


def profile_table(raw: Path, top: int = 12) -> str:
    """Share of samples per innermost project/rclpy function of a py-spy raw (collapsed) profile."""
    from collections import Counter

    if not raw.exists():
        return "(no profile)\n"
    leaf: Counter[str] = Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():  # not a sample line
            continue
        frames = [f.split(" (")[0] + " (" + f.split(" (")[1].split(":")[0].split("/")[-1] + ")"
                  for f in stack.split(";") if " (" in f]
        total += int(count)
        leaf[frames[-1] if frames else "?"] += int(count)
    rows = [f"| {name} | {100.0 * n / total:.1f} % |" for name, n in leaf.most_common(top)]
    return f"{total} samples (Python frames, GIL-idle time excluded)\n\n| innermost function | share |\n" \
           "|---|---|\n" + "\n".join(rows) + "\n"


def lost(summary: dict[str, Any]) -> int:
    return sum(n - summary["bag_counts"].get(t, 0) for t, n in summary["published"].items())


def stop_repeatedly(run_dir: Path, victim: str, n: int) -> None:
    """Once the plant has started: stop `victim` (SIGSTOP) n times for FAULT_STOP_S, FAULT_RECOVER_S apart."""
    import os
    import signal

    from eha_control.tools.graph import node_pid, plant_started

    t_end = time.monotonic() + FAULT_START_GUARD_S
    while not plant_started(run_dir):
        if time.monotonic() > t_end:
            return  # the run's own failure reports why
        time.sleep(0.05)
    time.sleep(FAULT_RECOVER_S)
    pid = node_pid(run_dir, victim)
    if pid is None:
        return
    for _ in range(n):
        os.kill(pid, signal.SIGSTOP)
        time.sleep(FAULT_STOP_S)
        os.kill(pid, signal.SIGCONT)
        time.sleep(FAULT_RECOVER_S)


def fault_run(out: Path, victim: str, n: int, params: str | None) -> dict[str, Any]:
    """A realtime graph whose `victim` is stopped n times; the nodes' summaries (their reaction times)."""
    from eha_control.tools.graph import run_graph

    bag = out / f"{FAULT_RUNS[victim]}.mcap"  # named by what it measures: a node's name would match pgrep
    run_dir = bag.parent / (bag.stem + ".d")
    duration = (n + 2) * (FAULT_STOP_S + FAULT_RECOVER_S)
    injector = threading.Thread(target=stop_repeatedly, args=(run_dir, victim, n), daemon=True)
    injector.start()
    code = run_graph(graph_args(bag, True, duration, params, log_level="info"))  # info: "graph ready"
    injector.join(timeout=FAULT_START_GUARD_S)
    # exit 1 is expected when a stop outlasts a node's own limits; the summaries are what is measured
    if not (run_dir / "plant_node.json").exists() or not (run_dir / "controller_node.json").exists():
        raise RuntimeError(f"fault run ({victim} stopped) failed, exit {code}")
    return {n: json.loads((run_dir / f"{n}.json").read_text()) for n in ("plant_node", "controller_node")}


def chain_kill_figures(out: Path, n: int, params: str | None) -> dict[str, Any]:
    """`n` killed-chain trials on CAN (tools/netns.py): the kill -> first 0 mA frame, p50/p99/max [ms]."""
    from eha_control.tools import netns

    nan = float("nan")
    res: dict[str, Any] = {"chain_kill_zero_p50_ms": nan, "chain_kill_zero_p99_ms": nan,
                           "chain_kill_zero_max_ms": nan, "chain_kill_zero_p99_ms_n": 0, "chain_kill_unsafe": 0}
    why = netns.unavailable() if n > 0 else "--can-kills 0"
    if why:
        res["chain_kill_skipped"] = why
        return res
    times = []
    with netns.namespace(f"ehabench{os.getpid()}") as ns:
        for i in range(n):
            trial = netns.kill_trial(ns, out / f"kill-{i}.d", params)
            if not trial.safe():  # counted and said, never dropped
                res["chain_kill_unsafe"] += 1
                print(f"bench: killed chain {i}: the bus did not settle at 0 mA, driver disabled: "
                      f"{trial.after[-3:]}", file=sys.stderr)
                continue
            times.append(trial.zero_ms())
    if times:
        res.update({"chain_kill_zero_p50_ms": percentile(times, 50), "chain_kill_zero_p99_ms": percentile(times, 99),
                    "chain_kill_zero_max_ms": max(times), "chain_kill_zero_p99_ms_n": len(times)})
    return res


def can_ab_figures(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The rig deployment's A/B (tools/can_ab.py): `--can-ab` rounds of Case 4 and PI + FF over CAN, composed,
    alternated, and `--can-ab-hog` more beside a CPU hog; each run's figures go to can_ab.json beside the bench's
    JSON, the medians into the bench's figures (can_ab_*; can_ab_hog_*)."""
    from eha_control.tools import can_ab

    res: dict[str, Any] = {}
    runs: list[dict[str, Any]] = []
    for prefix, n, hog in (("can_ab", args.can_ab, False), ("can_ab_hog", args.can_ab_hog, True)):
        if n <= 0:
            continue
        r = can_ab.ab(n, out / prefix, args.can_ab_duration, hog=hog, params=args.params or can_ab.PLANTS["ideal"])
        if "can_ab_skipped" in r:
            return {"can_ab_skipped": r["can_ab_skipped"]}
        runs += r.pop("runs")
        res.update({f"{prefix}_{k}": v for k, v in r.items()})
    if runs:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).with_name("can_ab.json").write_text(json.dumps(runs, indent=1, default=float))
    return res


def reaction_figures(name: str, summary: dict[str, Any], timeout: float, bare_p99_ms: float) -> dict[str, float]:
    """`{name}_p50_ms`, `{name}_p99_ms`, `{name}_max_ms`, the count, and the p99's lateness past the
    timeout as a ratio to the bare loop's p99 period (the same run's baseline)."""
    r = {k: summary.get(f"{name}_{k}_ms", math.nan) for k in ("p50", "p99", "max")}
    out = {f"{name}_{k}_ms": v for k, v in r.items()}
    out[f"{name}_p99_ms_n"] = summary.get(f"{name}_count", 0.0)
    out[f"ratio_{name}_late_vs_bare"] = (r["p99"] - 1e3 * timeout) / bare_p99_ms
    return out


def run_bench(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    period = 1.0 / float(params["controller_node"]["rate_hz"])
    res: dict[str, Any] = {"machine": machine()}
    res.update(bench_step(params))
    res.update(bench_plant(params))
    ctl_p = params["controller_node"]
    sched = (int(ctl_p.get("nice", 0)), int(ctl_p.get("rt_priority", 0)))
    res["baseline_nice"], res["baseline_rt_priority"] = sched
    # The graph's nodes hold the idle-state bound while they run; held here for the whole bench, so the
    # baselines (alone, before the graph) are measured under the same idle policy as the graph.
    dma = int(ctl_p.get("cpu_dma_latency", -1))
    res["system_cpu_dma_latency_us"] = read_cpu_dma_latency()
    n_wake = max(1, min(WAKE_PERIODS, int(args.duration / period)))
    res["wake_cpu_us_default"] = wake_cost(period, n_wake)
    why = hold_cpu_dma_latency(dma)
    res["wake_cpu_us_held"] = wake_cost(period, n_wake)
    res["wake_cpu_us_default_n"] = res["wake_cpu_us_held_n"] = n_wake
    if why:
        print(f"bench: cpu_dma_latency {dma} us not held ({why})", file=sys.stderr)
    res["cpu_dma_latency_us"] = float(dma) if not why and dma >= 0 else -1.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        # The baselines run alone, in this run, right before the graph: the reference for the ratios.
        for kind in ("bare", "naive_timer"):
            res.update(baseline_process(kind, period, args.duration, sched, out))
        graphs = composed_figures(out / "measured", args, period)
        wd = fault_run(out / "faults", "controller_node", args.faults, args.params)["plant_node"]
        st = fault_run(out / "faults", "plant_node", args.faults, args.params)["controller_node"]
        res.update(chain_kill_figures(out / "kills", args.can_kills, args.params))
        res.update(can_ab_figures(out / "can_ab", args))
        if args.loaded_baselines:  # again, each in a process of its own at the controller's nice, beside a graph
            span = args.duration - BASELINE_START_S
            loaded: dict[str, Any] = {}
            timers = [threading.Timer(BASELINE_START_S, lambda k=kind: loaded.update(
                baseline_process(k, period, span, sched, out, "-loaded"))) for kind in ("bare", "naive_timer")]
            for t in timers:
                t.start()
            rt_loaded = graph_run(out / "loaded", True, args.duration, args.params)
            for t in timers:
                t.join(timeout=args.duration + 30.0)
            res.update({k.replace("_period", "_loaded_period", 1).replace("_rate", "_loaded_rate", 1): v
                        for k, v in loaded.items()})
            res["period_p99_ms_beside_baselines"] = rt_loaded["controller_loop"]["period_p99_ms"]
        if args.profile:  # a run of its own: py-spy's sampling costs CPU the measured runs must not lose
            prof: dict[str, str] = {}
            th = threading.Timer(BASELINE_START_S, lambda: prof.update(
                profile_nodes(out, PROFILED, args.duration / 2)))
            th.start()
            graph_run(out / "profiled", True, args.duration, args.params)
            th.join(timeout=args.duration + 30.0)
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            for n, table in prof.items():
                print(f"## profile: {n} (realtime graph)\n{table}")
                (Path(args.json).parent / f"profile-{n}.md").write_text(table)
    res.update(graphs)
    res.update(reaction_figures("watchdog_reaction", wd.get("watchdog_reaction", {}),
                                float(params["plant_node"]["watchdog_timeout"]), res["bare_period_p99_ms"]))
    res.update(reaction_figures("stale_reaction", st.get("loop", {}),
                                float(params["controller_node"]["state_timeout"]), res["bare_period_p99_ms"]))
    res["ratio_period_vs_bare"] = res["period_p99_ms"] / res["bare_period_p99_ms"]
    res["ratio_period_vs_naive_timer"] = res["period_p99_ms"] / res["naive_timer_period_p99_ms"]
    if "bare_loaded_period_p99_ms" in res:
        p = res["period_p99_ms_beside_baselines"]
        res["ratio_period_vs_bare_loaded"] = p / res["bare_loaded_period_p99_ms"]
        res["ratio_period_vs_naive_timer_loaded"] = p / res["naive_timer_loaded_period_p99_ms"]
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    md = markdown(res)
    Path(args.json).with_suffix(".md").write_text(md)
    print(md)
    print(f"bench: {args.json} and {Path(args.json).with_suffix('.md')}")
    return 0


TARGETS = [  # key, target text, check
    ("step_us_median", "<= 20", lambda r: r["step_us_median"] <= 20.0),
    ("plant_rtf", ">= 10", lambda r: r["plant_rtf"] >= 10.0),
    ("period_p99_ms", "<= 1.25 x bare_period_p99_ms", lambda r: r["ratio_period_vs_bare"] <= 1.25),
    ("period_p99_ms", "<= 0.5 x naive_timer_period_p99_ms", lambda r: r["ratio_period_vs_naive_timer"] <= 0.5),
    ("latency_p99_ms", "<= 0.5", lambda r: r["latency_p99_ms"] <= 0.5),
    ("lockstep_rtf", ">= 1", lambda r: r["lockstep_rtf"] >= 1.0),
    ("composed_latency_p99_ms", "<= 0.5", lambda r: r["composed_latency_p99_ms"] <= 0.5),
    ("composed_controller_rate_hz", "1000 +- 10", lambda r: abs(r["composed_controller_rate_hz"] - 1000.0) <= 10.0),
    ("composed_lockstep_rtf", ">= 2", lambda r: r["composed_lockstep_rtf"] >= 2.0),
    ("lockstep_bit_exact", "= 1 (composed = separate)", lambda r: r["lockstep_bit_exact"] == 1.0),
    ("recorder_lost", "= 0", lambda r: r["recorder_lost"] == 0),
    ("watchdog_reaction_p99_ms", "<= 10", lambda r: r["watchdog_reaction_p99_ms"] <= 10.0),
    ("stale_reaction_p99_ms", "<= 10", lambda r: r["stale_reaction_p99_ms"] <= 10.0),
    ("chain_kill_zero_p99_ms", "<= 10", lambda r: r["chain_kill_zero_p99_ms"] <= 10.0),
    ("chain_kill_unsafe", "= 0", lambda r: r["chain_kill_unsafe"] == 0),
    ("can_ab_case4_rate_hz_min", ">= 995 (CAN, composed, from the bag's state stamps)",
     lambda r: r.get("can_ab_case4_rate_hz_min", 0.0) >= 995.0),
    ("can_ab_case4_failed_runs", "== 0 (every run started and ended cleanly)",
     lambda r: r.get("can_ab_case4_failed_runs", 1) == 0 and r.get("can_ab_casepi_failed_runs", 1) == 0),
    ("can_ab_case4_rms_mm_max", "<= 0.003", lambda r: r.get("can_ab_case4_rms_mm_max", math.inf) <= 0.003),
    ("can_ab_case4_max_mm_max", "<= 0.03", lambda r: r.get("can_ab_case4_max_mm_max", math.inf) <= 0.03),
    ("can_ab_ratio_rms_case4_vs_pi", "<= 0.5", lambda r: r.get("can_ab_ratio_rms_case4_vs_pi", math.inf) <= 0.5),
    ("can_ab_case4_cpu_product_loop_median", "<= 0.5 core",
     lambda r: r.get("can_ab_case4_cpu_product_loop_median", math.inf) <= 0.5),
    ("can_ab_case4_cpu_emulator_loop_median", "<= 0.15 core",
     lambda r: r.get("can_ab_case4_cpu_emulator_loop_median", math.inf) <= 0.15),
]


def markdown(r: dict[str, Any]) -> str:
    lines = [f"Benchmark on {r['machine']}", "", "| figure | value | samples | target | met |", "|---|---|---|---|---|"]
    for key, text, ok in TARGETS:
        met = "yes" if ok(r) else "NO"
        if key.startswith("chain_kill") and "chain_kill_skipped" in r:
            met = f"not measured: {r['chain_kill_skipped']}"
        if key.startswith("can_ab") and key not in r:
            met = f"not measured: {r.get('can_ab_skipped', '--can-ab 0')}"
        value = f"{r[key]:.4g}" if key in r else "-"
        lines.append(f"| {key} | {value} | {r.get(key + '_n', '')} | {text} | {met} |")
    lines += ["", "| more | value |", "|---|---|"]
    for key in ("bare_period_p99_ms", "naive_timer_period_p99_ms", "ratio_period_vs_bare",
                "ratio_period_vs_naive_timer", "bare_rate_hz", "naive_timer_rate_hz",
                "period_p99_ms_beside_baselines", "bare_loaded_period_p99_ms", "naive_timer_loaded_period_p99_ms",
                "ratio_period_vs_bare_loaded", "ratio_period_vs_naive_timer_loaded",
                "period_p50_ms", "period_max_ms", "controller_rate_hz", "plant_rate_hz", "missed_deadlines",
                "latency_p50_ms", "realtime_rms_err_mm", "lockstep_rms_err_mm", "step_us_p99", "plant_step_us",
                "cpu_s_per_sim_s_realtime", "cpu_s_per_sim_s_lockstep", "composed_period_p99_ms",
                "composed_latency_p50_ms", "composed_missed_deadlines", "composed_realtime_rms_err_mm",
                "composed_cpu_s_per_sim_s_realtime", "composed_cpu_s_per_sim_s_lockstep",
                "ratio_latency_p99_ms_composed_vs_separate", "ratio_latency_p50_ms_composed_vs_separate",
                "ratio_cpu_s_per_sim_s_realtime_composed_vs_separate",
                "ratio_cpu_s_per_sim_s_lockstep_composed_vs_separate", "ratio_lockstep_rtf_composed_vs_separate",
                "cpu_dma_latency_us",
                "system_cpu_dma_latency_us", "wake_cpu_us_default", "wake_cpu_us_held",
                "watchdog_reaction_p50_ms", "watchdog_reaction_max_ms", "ratio_watchdog_reaction_late_vs_bare",
                "stale_reaction_p50_ms", "stale_reaction_max_ms", "ratio_stale_reaction_late_vs_bare",
                "chain_kill_zero_p50_ms", "chain_kill_zero_max_ms",
                *(f"{p}_case{c}_{k}" for p in ("can_ab", "can_ab_hog") for c in ("4", "pi")
                  for k in ("rate_hz_min", "gap_share_pct_median", "rms_mm_median", "max_mm_max", "zero_applied_median",
                            "emulator_overruns_median", "fixture_failed_runs", "at_limit_runs",
                            "bare_late_periods_median", "steal_s_median", "cpu_product_loop_median",
                            "cpu_emulator_loop_median", "cpu_product_startup_s_median", "peak_at_host_stall_runs",
                            "max_mm_outside_stalls_max")),
                "can_ab_hog_ratio_rms_case4_vs_pi"):
        if key in r:
            lines.append(f"| {key} | {r[key]:.4g} |")
    return "\n".join(lines) + "\n"


def machine() -> str:
    import os
    import platform

    return f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus, Python {sys.version.split()[0]}, " \
           f"load {os.getloadavg()[0]:.2f} at start"


if __name__ == "__main__":
    raise SystemExit(baseline_main(sys.argv[1:]))
