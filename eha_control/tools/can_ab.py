"""The rig deployment's A/B over CAN: Case 4 against PI + FF, composed chain and rig emulator on
python-can's udp_multicast inside a private network namespace (root), runs alternated.

Each run is `./eha.sh run --mode can --compose --with-emulator --case C`. Figures per run:
- the sample rate from the bag's state stamps (the encoder's sample instants) [Hz]; from the recorder's
  receipts of the states (each published once the chain had its frames), and from the bridge's count of
  ENCODER arrivals (whole run): the share of intervals over 1.5 ms and the longest one [ms];
- tracking RMS and max error over 2 s to the end [mm], max |applied current| and whether it reached
  the current limit;
- the emulator's overruns (a fixture failure beyond `can_run.FIXTURE_OVERRUNS_MAX`), the valve guard's
  watchdog trips and the driver's (the emulator's, whole run): the valve went to 0 mA because no fresh command
  came (with `chain_io` a stalled chain sends nothing, and it is the driver's watchdog that acts);
- CPU per second of loop, start-up and shutdown excluded: each process's utime + stime from /proc between
  1 s after the graph's start gate and 1 s before its end, over the wall time between (chain_node, its
  CAN I/O child, recorder, reference; the emulator apart); start-up and shutdown CPU beside it (the run's
  whole CPU minus the loop share).
- the machine beside it: a bare 1 kHz deadline loop at the emulator's SCHED_FIFO priority counts the periods it
  started late and the host's stalls (STALL_MS or more: on this VM the hypervisor not
  running a vCPU, phase-locked to 100 ms); each run says whether its largest error lies at such a stall, and its
  largest error outside them;
`hog=True` runs one CPU hog (`while True: pass`, nice 0) beside each run.
Used by `./eha.sh bench --can-ab N` (figures `can_ab_*`) and runnable alone:
`python -m eha_control.tools.can_ab N [--hog] [--duration S] [--json FILE] [--case 4|pi] [--vs NODE.PARAM=VALUE]`
(`--vs`: each case also with one parameter changed, alternated: an A/B of that parameter).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.bag.metrics import answered_end, load_series, tracking_errors
from eha_control.config import config_file
from eha_control.tools import netns
from eha_control.tools.can_run import FIXTURE_OVERRUNS_MAX

# the emulator's plant by name: the params overlay that selects it (None: the emulator's own plant_profile)
PLANTS: dict[str, str | None] = {"ideal": str(config_file("ideal_emulator.yaml")), "rig": None}
GAP_MS = 1.5  # a state interval longer than this counts as a gap [ms]
SETTLE_S = 1.0  # CPU window: from this long after the start gate to this long before the end [s]
T_FROM_S = 2.0  # tracking window start [s]
CLK_TCK = os.sysconf("SC_CLK_TCK")
PROBE_PRIORITY = 60  # the bare probe loop's SCHED_FIFO priority: the emulator's (config/eha.yaml)
# A probe period started this late: its CPU ran nothing of ours meanwhile (above every product thread, the probe is
# delayed only by the kernel, the emulator's step of ~0.2 ms, or the hypervisor not running the vCPU) [ms]
STALL_MS = 2.0
# After a host stall the error it caused decays with the loop's slowest designed pole (about 100 /s): errors
# within this long after a stall's end are the stall's [s]
STALL_RECOVERY_S = 0.05
PROBE, EMULATOR = 0, -1  # the source of a stall: the bare probe saw it, or the emulator
NODES = ("chain_node", "can_bridge_node", "dob_node", "controller_node", "recorder_node", "reference_node")
PRODUCT = (*NODES, "can_io")


def cpu_s(pid: int) -> float:
    """utime + stime of a process [s] (NaN if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def run_pids(run_dir: Path) -> dict[str, int]:
    """The run's processes by role (chain_node's CAN I/O child as can_io)."""
    from eha_control.tools.graph import node_pid

    pids = {n: node_pid(run_dir, n) for n in NODES}
    found = subprocess.run(["pgrep", "-f", f"rig_emulator .*{run_dir}/"], capture_output=True, text=True).stdout.split()
    pids["rig_emulator"] = int(found[0]) if found else None
    bridge = pids["chain_node"] or pids["can_bridge_node"]
    if bridge is not None:  # the I/O child: a spawned child (not the resource tracker), the busiest
        kids = [c for c in children(bridge) if b"spawn_main" in _cmdline(c)]
        pids["can_io"] = max(kids, key=cpu_s) if kids else None
    return {k: v for k, v in pids.items() if v is not None}


def state_figures(bag: Path, current_limit: float, host_stalls: list[list[float]] | None = None) -> dict[str, Any]:
    """Figures of the bag over the tracking window (T_FROM_S to the last answered state). With the machine's
    `host_stalls` ([wall-clock start (s), length (ms), source]): how many fell in the window, whether the largest
    error lies within one (from a period before its start to STALL_RECOVERY_S after its end), and the largest
    error outside them (NaN if the stalls cover the whole window)."""
    s = load_series(bag)
    st = np.array([r[0] for r in s["state"]], dtype=np.int64)
    if len(st) < 10:
        raise RuntimeError(f"{bag}: {len(st)} states")
    err = np.array(tracking_errors(s))
    end = answered_end(s)  # states after it were published while the chain stopped
    t_end = float(err[-1, 0]) if end is None else min(float(err[-1, 0]), end)
    t = (st - st[0]) * 1e-9
    sel = (t >= T_FROM_S) & (t <= t_end)
    # gaps between the recorder's receipts: the stamps are sample instants (canbus/sample_clock.py), which a
    # late or bunched frame keeps; the receipts show when the product had each sample
    rx = np.array(s["state_log"], dtype=np.int64)
    d_ms = np.diff(rx[sel]) * 1e-6
    in_window = (err[:, 0] >= T_FROM_S) & (err[:, 0] <= t_end)
    e_mm = 1e3 * err[in_window, 1]
    t_err = st[0] * 1e-9 + err[in_window, 0]  # the samples' instants, system clock [s]
    near, stalls_in = near_stalls(t_err, host_stalls or [])
    peak = int(np.argmax(np.abs(e_mm)))
    t0_log = s["state_log"][0] + int(T_FROM_S * 1e9)
    t1_log = s["state_log"][int(np.nonzero(sel)[0][-1])]
    applied = np.array([u for tl, u in s["applied"] if t0_log <= tl <= t1_log])
    return {"rate_hz": (sel.sum() - 1) / (t[sel][-1] - t[sel][0]),
            "gap_share_pct": 100.0 * float(np.mean(d_ms > GAP_MS)), "gaps": int(np.sum(d_ms > GAP_MS)),
            "max_gap_ms": float(d_ms.max()), "rms_mm": float(np.sqrt(np.mean(e_mm ** 2))),
            "max_mm": float(np.abs(e_mm).max()), "max_applied_mA": float(np.abs(applied).max()),
            "at_limit": bool(np.abs(applied).max() >= current_limit - 1e-9),
            "zero_applied": int(np.sum(applied == 0.0)),
            "host_stalls_in_window": stalls_in, "host_stall_max_ms": max((ms for _t, ms, _c in host_stalls or []),
                                                                         default=0.0),
            "peak_at_host_stall": bool(near[peak]),
            "max_mm_outside_stalls": float(np.abs(e_mm[~near]).max()) if (~near).any() else math.nan}


def near_stalls(t: np.ndarray, stalls: list[list[float]]) -> tuple[np.ndarray, int]:
    """Which sample instants `t` [s] lie within a stall ([start (s), length (ms), source]: from a period before
    its start to STALL_RECOVERY_S after its end), and how many stalls overlap [t[0], t[-1]]."""
    near = np.zeros(len(t), dtype=bool)
    n = 0
    for t_s, ms, _source in stalls:
        t_e = t_s + 1e-3 * ms
        near |= (t >= t_s - 1e-3) & (t <= t_e + STALL_RECOVERY_S)
        n += int(bool(len(t)) and t_e >= t[0] and t_s <= t[-1])  # a Python int: the figures go to JSON
    return near, n


def bare_probe(seconds: float, priority: int, cpu: int | None = None) -> dict[str, Any]:
    """The machine beside a run: a bare 1 kHz deadline loop at the emulator's SCHED_FIFO priority, pinned to `cpu`
    (periods started more than 1 ms late, the latest; the stalls: each run of periods more than STALL_MS late as
    [wall-clock time of its first deadline (s), its lateness (ms)]) and the hypervisor's steal time over the span."""
    steal0 = int(Path("/proc/stat").read_text().split()[8])
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:
        pass
    t0, k, late_n, late_max = time.monotonic(), 0, 0, 0.0
    stalls: list[list[float]] = []
    in_stall = False
    while k * 1e-3 < seconds:
        deadline = t0 + k * 1e-3
        wait = deadline - time.monotonic()
        if wait > 0.0:
            time.sleep(wait)
        now = time.monotonic()
        late = now - deadline
        late_n += late > 1e-3
        late_max = max(late_max, late)
        if late > 1e-3 * STALL_MS and not in_stall:
            stalls.append([time.time() - late, 1e3 * late])
        in_stall = late > 1e-3 * STALL_MS
        k += 1
    steal = (int(Path("/proc/stat").read_text().split()[8]) - steal0) / CLK_TCK
    return {"bare_late_periods": late_n, "bare_late_max_ms": 1e3 * late_max, "steal_s": steal, "stalls": stalls}


def start_probe(duration: float) -> subprocess.Popen:
    """The bare probe beside a run, unpinned (one pinned probe per CPU made the chain and the emulator stall
    35-64 ms in 3 of 5 runs: docs/performance.md, "CAN: the host's stalls")."""
    return subprocess.Popen([sys.executable, "-m", "eha_control.tools.can_ab", "--probe", str(duration),
                             "--probe-priority", str(PROBE_PRIORITY)], stdout=subprocess.PIPE, text=True)


def machine_figures(probe_out: str, emulator_stalls: list[list[float]]) -> dict[str, Any]:
    """The probe's figures, its stalls merged with the emulator's (runs of overrun steps: FIFO above the product,
    so its CPU was taken from it) as [wall-clock start (s), length (ms), source] in time order."""
    r = json.loads(probe_out)
    stalls = sorted([[t, ms, PROBE] for t, ms in r.pop("stalls")] + [[t, ms, EMULATOR] for t, ms in emulator_stalls])
    return {**r, "host_stalls": stalls}


def one_run(ns: str, out: Path, case: str, duration: float, hog: bool, params: str | None = None,
            compose: bool = True) -> dict[str, Any]:
    """One CAN run with the emulator (composed, or separate processes); its figures."""
    name = f"{case}-{'c' if compose else 's'}-{time.strftime('%H%M%S')}"
    bag, run_dir = out / f"{name}.mcap", out / f"{name}.d"
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "eha_control.tools.cli", "run", "--mode", "can",
           *(["--compose"] if compose else []), "--with-emulator", "--case", case, "--duration", str(duration),
           "--can-interface", "udp_multicast", "--can-channel", netns.group(), "--record", str(bag),
           "--log-level", "info"]
    cmd += ["--params", params] if params else []
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
    probe = start_probe(duration)
    t_start = time.monotonic()
    run = subprocess.Popen(cmd, env=netns.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = run_dir / ("chain_node.log" if compose else "can_bridge_node.log")
        while not (log.exists() and netns.STARTED in log.read_text()):
            if run.poll() is not None or time.monotonic() - t_start > netns.START_GUARD_S:
                raise RuntimeError(f"the CAN run {name} did not start: {run.communicate()[1][-500:]}")
            time.sleep(0.02)
        t_gate = time.monotonic()
        time.sleep(SETTLE_S)
        pids = run_pids(run_dir)
        t_a, cpu_a = time.monotonic(), {k: cpu_s(p) for k, p in pids.items()}
        time.sleep(max(0.0, duration - 2 * SETTLE_S - (time.monotonic() - t_gate)))
        t_b, cpu_b = time.monotonic(), {k: cpu_s(p) for k, p in pids.items()}
        _stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
        probe_out = probe.communicate(timeout=duration + 60)[0]
    if run.returncode not in (0,):
        raise RuntimeError(f"the CAN run {name} exited {run.returncode}: {stderr.strip()[-500:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    emu = json.loads((run_dir / "rig_emulator.json").read_text())
    bridge = json.loads((run_dir / "can_bridge_node.json").read_text())
    limit = float(yaml.safe_load((run_dir / "params.yaml").read_text())["can_bridge_node"]["ros__parameters"]
                  ["current_limit"])
    loop = {k: (cpu_b[k] - cpu_a[k]) / (t_b - t_a) for k in cpu_a}
    whole = {"can_io": float(bridge["can"].get("io_cpu_s", math.nan)),
             "rig_emulator": float(emu.get("cpu_s", math.nan))}
    for n in NODES:  # one process counted once: composed, every member reports the chain's CPU
        f = run_dir / f"{n}.json"
        if f.exists() and n in loop:
            whole[n] = float(json.loads(f.read_text()).get("cpu_s", math.nan))
    loop_s = t_b - t_a
    machine = machine_figures(probe_out, emu.get("stalls", []))
    return {"case": case, "bag": str(bag), "hog": hog, "compose": compose, **machine,
            **state_figures(bag, limit, machine["host_stalls"]),
            "emulator_overruns": int(emu.get("overruns", -1)),
            "fixture_ok": int(emu.get("overruns", 0)) <= FIXTURE_OVERRUNS_MAX,
            "guard_watchdog_trips": int(bridge["can"].get("guard_watchdog_trips", -1)),
            # the driver's own watchdog (the emulator's: no fresh VALVE_CMD for watchdog_timeout), whole run: with
            # chain_io it is what takes the valve to 0 mA when the chain stalls
            "driver_watchdog_trips": int(emu.get("watchdog_trips", -1)),
            # ENCODER frames arriving > 1.5 periods after the one before, over the whole run (the bridge's count)
            "arrival_gap_share_pct": 100.0 * int(bridge["can"].get("encoder_gaps", 0))
            / max(1, int(bridge["can"].get("rx_encoder", 0))),
            "arrival_gap_max_ms": float(bridge["can"].get("encoder_gap_max_ms", math.nan)),
            "cpu_loop": loop, "cpu_product_loop": sum(loop.get(k, 0.0) for k in PRODUCT),
            "cpu_emulator_loop": loop.get("rig_emulator", math.nan),
            # start-up and shutdown: the whole run's CPU less the loop's rate over the run's duration
            "cpu_product_startup_s": sum(whole.get(k, 0.0) for k in PRODUCT if k in loop)
            - duration * sum(loop.get(k, 0.0) for k in PRODUCT),
            "cpu_emulator_startup_s": whole["rig_emulator"] - duration * loop.get("rig_emulator", 0.0),
            "loop_window_s": loop_s, "summary_rms_mm": summary.get("rms_err_mm")}


def vs_overlay(out: Path, params: str | None, vs: str) -> str:
    """A params overlay: `params` (a file, or none) with one more parameter, `vs` = 'NODE.PARAM=VALUE'."""
    target, _, value = vs.partition("=")
    node, _, name = target.partition(".")
    if not node or not name or not value:
        raise ValueError(f"--vs {vs!r} is not NODE.PARAM=VALUE")
    data = yaml.safe_load(Path(params).read_text()) if params else {}
    data = data or {}
    data.setdefault(node, {}).setdefault("ros__parameters", {})[name] = yaml.safe_load(value)
    path = out / f"vs-{node}-{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def ab(n: int, out: Path, duration: float = 10.0, hog: bool = False, cases: tuple[str, ...] = ("4", "pi"),
       params: str | None = None, compose: bool = True, vs: str | None = None) -> dict:
    """`n` rounds of the cases alternated, in one network namespace; the runs and their medians. With `vs`
    ('NODE.PARAM=VALUE'), each case runs with `params` and then with that parameter changed (case label 'Cvs')."""
    why = netns.unavailable()
    if why:
        return {"can_ab_skipped": why}
    out.mkdir(parents=True, exist_ok=True)
    variants = [("", params)] + ([("vs", vs_overlay(out, params, vs))] if vs else [])
    labels = tuple(c + tag for c in cases for tag, _ in variants)
    runs: list[dict[str, Any]] = []
    with netns.namespace(f"eha_ab_{os.getpid()}") as ns:
        for _ in range(n):
            for case in cases:
                for tag, p in variants:
                    try:
                        runs.append({**one_run(ns, out, case, duration, hog, p, compose), "label": case + tag})
                        print(line(runs[-1]), file=sys.stderr, flush=True)
                    except RuntimeError as exc:  # a run that failed is a figure too: counted, the A/B goes on
                        runs.append({"case": case, "label": case + tag, "hog": hog, "compose": compose,
                                     "failed": str(exc)})
                        print(f"case {case + tag:>4}: FAILED: {exc}", file=sys.stderr, flush=True)
    return {"runs": runs, **medians(runs, labels)}


def medians(runs: list[dict[str, Any]], cases: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    for c in cases:
        out[f"case{c}_failed_runs"] = sum("failed" in r for r in runs if r.get("label", r["case"]) == c)
        rs = [r for r in runs if r.get("label", r["case"]) == c and "failed" not in r]
        if not rs:
            continue
        for k in ("rate_hz", "gap_share_pct", "max_gap_ms", "arrival_gap_share_pct", "arrival_gap_max_ms",
                  "rms_mm", "max_mm", "emulator_overruns", "zero_applied", "driver_watchdog_trips",
                  "bare_late_periods", "steal_s", "host_stalls_in_window", "max_mm_outside_stalls",
                  "cpu_product_loop", "cpu_emulator_loop", "cpu_product_startup_s", "cpu_emulator_startup_s"):
            out[f"case{c}_{k}_median"] = statistics.median(r[k] for r in rs)
        out[f"case{c}_rate_hz_min"] = min(r["rate_hz"] for r in rs)
        out[f"case{c}_rms_mm_max"] = max(r["rms_mm"] for r in rs)
        out[f"case{c}_max_mm_max"] = max(r["max_mm"] for r in rs)
        out[f"case{c}_max_mm_outside_stalls_max"] = max(r["max_mm_outside_stalls"] for r in rs)
        out[f"case{c}_peak_at_host_stall_runs"] = sum(r["peak_at_host_stall"] for r in rs)
        out[f"case{c}_runs"] = len(rs)
        out[f"case{c}_at_limit_runs"] = sum(r["at_limit"] for r in rs)
        out[f"case{c}_fixture_failed_runs"] = sum(not r["fixture_ok"] for r in rs)
    if "case4_rms_mm_median" in out and "casepi_rms_mm_median" in out:
        out["ratio_rms_case4_vs_pi"] = out["case4_rms_mm_median"] / out["casepi_rms_mm_median"]
    return out


def line(r: dict[str, Any]) -> str:
    cpu = " ".join(f"{k}={v:.3f}" for k, v in r["cpu_loop"].items())
    mode = ("" if r["compose"] else " separate") + (" +hog" if r["hog"] else "")
    return (f"case {r.get('label', r['case']):>2}{mode}: {r['rate_hz']:.1f} Hz, gaps>{GAP_MS} ms: arrivals "
            f"{r['arrival_gap_share_pct']:.2f} % (max {r['arrival_gap_max_ms']:.2f} ms), receipts "
            f"{r['gap_share_pct']:.2f} % (max {r['max_gap_ms']:.2f} ms), RMS {r['rms_mm']:.5f} mm, max "
            f"{r['max_mm']:.4f} mm, |u| max {r['max_applied_mA']:.2f} mA, 0 mA periods {r['zero_applied']}, "
            f"emulator overruns {r['emulator_overruns']}, driver watchdog trips {r['driver_watchdog_trips']}; "
            f"machine: bare FIFO loops {r['bare_late_periods']} periods >1 ms late (max "
            f"{r['bare_late_max_ms']:.2f} ms), {r['host_stalls_in_window']} stalls >{STALL_MS} ms in the window "
            f"(largest error {'at' if r['peak_at_host_stall'] else 'away from'} one; outside them "
            f"{r['max_mm_outside_stalls']:.4f} mm), steal {r['steal_s']:.2f} s; CPU per s of loop: "
            f"product {r['cpu_product_loop']:.3f}, emulator {r['cpu_emulator_loop']:.3f} ({cpu}); start-up and "
            f"shutdown CPU: product {r['cpu_product_startup_s']:.2f} s, emulator {r['cpu_emulator_startup_s']:.2f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="can_ab", description=__doc__.splitlines()[0])
    ap.add_argument("rounds", type=int, nargs="?", default=1)
    ap.add_argument("--probe", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--probe-priority", type=int, default=PROBE_PRIORITY, help=argparse.SUPPRESS)
    ap.add_argument("--probe-cpu", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--hog", action="store_true")
    ap.add_argument("--out", default="out/bench/can_ab")
    ap.add_argument("--json", default=None)
    ap.add_argument("--params", default=None, help="a params overlay (default: the --plant one)")
    ap.add_argument("--plant", choices=PLANTS, default="ideal",
                    help="the emulator's plant: ideal (model (7), config/ideal_emulator.yaml) or rig (rig-like, "
                         "its plant_profile); --params replaces it")
    ap.add_argument("--separate", action="store_true", help="separate processes instead of the composed chain")
    ap.add_argument("--case", action="append", choices=("4", "pi"), default=None, help="the cases (default: both)")
    ap.add_argument("--vs", default=None, metavar="NODE.PARAM=VALUE",
                    help="each case also with this parameter changed, alternated (its figures as case 'Cvs')")
    a = ap.parse_args(argv)
    if a.probe is not None:  # the bare probe beside a run (a process of its own)
        print(json.dumps(bare_probe(a.probe, a.probe_priority, a.probe_cpu)))
        return 0
    try:
        r = ab(a.rounds, Path(a.out), a.duration, a.hog, tuple(a.case or ("4", "pi")), a.params or PLANTS[a.plant],
               not a.separate, a.vs)
    except (ValueError, OSError, yaml.YAMLError) as exc:
        print(f"can_ab: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(r, indent=1, default=float)
    if a.json:
        Path(a.json).write_text(text)
    print(json.dumps({k: v for k, v in r.items() if k != "runs"}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
