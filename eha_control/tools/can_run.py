"""`./eha.sh run --mode can` and `./eha.sh rig`: the graph against a CAN bus, and the rig emulator.

In can mode `can_bridge_node` replaces `plant_node`; the graph always runs in real time (a rig cannot
be stepped). `--with-emulator` also starts `rig_emulator` on the same bus with the run's parameters
(case, disturbance; its plant takes `rig_emulator.plant_profile`, config/rig_like.yaml by default) and
checks at the end that the frame counters of both sides agree.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can

from eha_control.tools.executables import node_command

BRIDGE = "can_bridge_node"
EMULATOR = "rig_emulator"
EMULATOR_STOP_S = 10.0
EMULATOR_START_S = 60.0  # the emulator's start-up: a hang guard, not a timing bound [s]
READY_LINE = "rig_emulator: ready, stepping"  # the emulator prints it once on the bus, right before its first step
FIXTURE_OVERRUNS_MAX = 10  # more emulator overruns in a run: its CAN figures measure the fixture, not the product
IN_PROCESS = ("virtual",)  # python-can interfaces that cannot reach another process


def graph(nodes: tuple[str, ...]) -> tuple[str, ...]:
    """The sim graph with plant_node replaced by the CAN bridge."""
    return tuple(BRIDGE if n == "plant_node" else n for n in nodes)


def prepare(args: argparse.Namespace, params: dict[str, dict[str, Any]]) -> str | None:
    """Set the bridge's bus, duration and realtime parameters; a reason string if the run cannot work."""
    b = params[BRIDGE]
    if args.can_interface:
        b["interface"] = args.can_interface
    if args.can_channel:
        b["channel"] = args.can_channel
    b["duration"] = float(args.duration)
    b["lockstep"] = False
    for gate in ("min_state_subscribers", "wait_for_recorder", "wait_for_answers"):  # plant_node's start gate
        b[gate] = params["plant_node"][gate]
    for node in ("dob_node", "controller_node"):  # the bridge and the emulator are normal-priority processes
        params[node]["rt_priority"] = int(b["chain_rt_priority"])
    if b["tx_phase_lock"]:  # VALVE_CMD goes out tx_offset after each encoder sample: the delay the design assumes
        params["controller_node"]["command_delay"] = float(b["tx_offset"])
    if b["interface"] in IN_PROCESS:
        return (f"--can-interface {b['interface']} is in-process only and cannot reach the rig or the emulator; "
                "use socketcan (can0, vcan0) or udp_multicast inside a private network namespace")
    try:  # fail fast with the reason instead of a bridge retrying to open a bus that is not there
        can.Bus(interface=b["interface"], channel=b["channel"], bitrate=int(b["bitrate"])).shutdown()
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        return f"cannot open CAN bus {b['interface']}:{b['channel']}: {exc}"
    return None


def emulator_args(params: dict[str, dict[str, Any]], params_file: Path, summary: Path) -> list[str]:
    b = params[BRIDGE]
    return ["--can-interface", str(b["interface"]), "--can-channel", str(b["channel"]),
            "--bitrate", str(int(b["bitrate"])), "--params", str(params_file), "--summary", str(summary)]


def start_emulator(args: argparse.Namespace, params: dict[str, dict[str, Any]], params_file: Path,
                   run_dir: Path) -> subprocess.Popen | None:
    """Start rig_emulator on the bridge's bus if --with-emulator (its stats go to rig_emulator.json)."""
    if not getattr(args, "with_emulator", False):
        return None
    path = run_dir / f"{EMULATOR}.log"
    log = open(path, "w")
    cmd = node_command(EMULATOR) + emulator_args(params, params_file, run_dir / f"{EMULATOR}.json")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    # The graph only once the emulator is on the bus: the bridge's first VALVE_CMD frames would be lost to an
    # emulator still importing (its counters would then not agree with the bridge's)
    t_end = time.monotonic() + EMULATOR_START_S
    while READY_LINE not in path.read_text():
        if proc.poll() is not None or time.monotonic() > t_end:
            stop_emulator(proc)
            raise RuntimeError(f"{EMULATOR} did not start: {path.read_text().strip()[-300:] or 'no output'}")
        time.sleep(0.02)
    return proc


def stop_emulator(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=EMULATOR_STOP_S)
    except subprocess.TimeoutExpired:
        print(f"eha.sh run: {EMULATOR} did not stop within {EMULATOR_STOP_S:.0f} s of SIGINT; killing it",
              file=sys.stderr)
        proc.kill()
        proc.wait()


def summary(run_dir: Path) -> dict[str, Any]:
    """CAN counters of the bridge (and the emulator, if it ran) and whether they agree."""
    out: dict[str, Any] = {}
    bf = run_dir / f"{BRIDGE}.json"
    ef = run_dir / f"{EMULATOR}.json"
    bridge = json.loads(bf.read_text()) if bf.exists() else {}
    can = bridge.get("can", {})
    keys = ("valve_sent", "send_errors", "rx_encoder", "lost_encoder", "rx_pressures", "lost_pressures",
            "rx_status", "lost_status", "rx_supply", "lost_supply", "crc_errors", "dlc_errors", "range_errors",
            "unknown_frames", "error_frames", "bus_off_events", "reopens", "tx_rate_hz", "tx_period_p99_ms",
            "missed_deadlines", "silence_resets", "tx_bus_down", "open_failures", "states", "states_unpaired",
            "node_states", "node_applied", "final_counters", "io_cpu_s")
    out["bridge"] = {k: can.get(k) for k in keys}
    if not ef.exists():
        out["emulator_missing"] = f"{EMULATOR} wrote no summary"
    else:
        emu = json.loads(ef.read_text())
        out["emulator"] = {k: emu.get(k) for k in ("valve_cmds", "cmd_gaps", "stale_cmds", "malformed",
                                                   "valve_rate_hz", "sent", "overruns", "steps", "watchdog_trips")}
        stalls = emu.get("stalls") or []  # runs of overrun steps: [wall-clock start (s), lag (ms)]
        out["emulator"]["stalls"] = len(stalls)
        out["emulator"]["stall_max_ms"] = max((ms for _t, ms in stalls), default=0.0)
        lost_rx = sum(int(can.get(f"lost_{k}", 0)) for k in ("encoder", "pressures", "status", "supply"))
        out["agree"] = (emu.get("valve_cmds") == can.get("valve_sent") and emu.get("cmd_gaps") == 0
                        and lost_rx == 0)
        out["fixture_ok"] = int(emu.get("overruns") or 0) <= FIXTURE_OVERRUNS_MAX
    return out


def print_summary(s: dict[str, Any]) -> None:
    b = s.get("bridge", {})
    print(f"CAN bridge: {b.get('valve_sent')} VALVE_CMD sent at {b.get('tx_rate_hz') or float('nan'):.1f} Hz "
          f"(p99 period {b.get('tx_period_p99_ms') or float('nan'):.3f} ms), {b.get('send_errors')} send errors; "
          f"received encoder {b.get('rx_encoder')} (lost {b.get('lost_encoder')}), pressures "
          f"{b.get('rx_pressures')} (lost {b.get('lost_pressures')}), status {b.get('rx_status')} "
          f"(lost {b.get('lost_status')}); bad frames crc {b.get('crc_errors')} dlc {b.get('dlc_errors')} "
          f"unknown {b.get('unknown_frames')}; bus-off {b.get('bus_off_events')}, reopens {b.get('reopens')}")
    e = s.get("emulator")
    if e:
        print(f"rig emulator: {e.get('valve_cmds')} VALVE_CMD received at {e.get('valve_rate_hz') or float('nan'):.1f}"
              f" Hz, gaps {e.get('cmd_gaps')}, stale {e.get('stale_cmds')}, malformed {e.get('malformed')}, "
              f"overruns {e.get('overruns')} ({e.get('stalls')} stalls, longest "
              f"{e.get('stall_max_ms') or 0.0:.1f} ms); counters agree: {s.get('agree')}")
        if not s.get("fixture_ok", True):
            print(f"FIXTURE: the rig emulator overran {e.get('overruns')} of {e.get('steps')} periods (more than "
                  f"{FIXTURE_OVERRUNS_MAX}): its physics ran late and its frames bunched; this run's timing and "
                  "tracking figures measure the emulator, not the product")
