"""`./eha.sh run --mode can` (tools/can_run.py, tools/netns.py): the chain priority it gives, and the node
graph against the emulator in separate processes on udp_multicast inside a private network namespace."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from eha_control.tools import netns as netns_tools

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)


# ----- separate processes: udp_multicast inside a private network namespace ----------------------
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def netns() -> Iterator[str]:
    reason = netns_tools.unavailable()
    if reason:
        pytest.skip(reason)
    try:
        with netns_tools.namespace(f"ehatest{os.getpid()}") as name:
            yield name
    except RuntimeError as exc:
        pytest.skip(f"needs root for a network namespace: {exc}")


def _can_run(netns: str, tmp_path: Path, duration: float, *extra: str) -> dict:
    """./eha.sh run --mode can --with-emulator in the namespace: the run's summary.json."""
    bag = tmp_path / "can.mcap"
    r = subprocess.run(["ip", "netns", "exec", netns, sys.executable, "-m", "eha_control.tools.cli", "run",
                        "--mode", "can", "--case", "4", "--duration", str(duration), "--with-emulator",
                        "--can-interface", "udp_multicast", "--can-channel", netns_tools.group(), "--record", str(bag),
                        *extra],
                       env=netns_tools.env(), cwd=ROOT, capture_output=True, text=True, timeout=120 + 10 * duration)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "can.d" / "summary.json").read_text())
    emu_log = (tmp_path / "can.d" / "rig_emulator.log").read_text()[-3000:]
    assert "emulator" in s["can"], f"{json.dumps(s['can'])}; stderr: {r.stderr[-3000:]}; rig_emulator.log: {emu_log!r}"
    return s


@pytest.mark.parametrize("compose", [False, True], ids=["separate", "composed"])
def test_graph_over_udp_multicast_in_netns(netns: str, tmp_path: Path, compose: bool) -> None:
    """./eha.sh run --mode can --with-emulator, separate processes or --compose (bridge, DOB and controller
    in chain_node): frame counters of both sides agree, nothing lost, everything published recorded (the
    run exits 0 only then)."""
    s = _can_run(netns, tmp_path, 2.0, *(("--compose",) if compose else ()))
    assert (tmp_path / "can.d" / "chain_node.log").exists() == compose
    can_s = s["can"]
    b, e = can_s["bridge"], can_s["emulator"]
    assert json.loads((tmp_path / "can.d" / "can_bridge_node.json").read_text())["can"]["final_counters"]
    why = json.dumps(can_s)
    assert b["valve_sent"] > 0 and e["valve_cmds"] == b["valve_sent"] and e["cmd_gaps"] == 0, why
    # The emulator runs at normal priority: on a loaded machine it overruns and re-bases, sending fewer
    # frames; however many it sends, each one arrives.
    assert b["rx_encoder"] > 0 and b["lost_encoder"] == 0 and b["lost_pressures"] == 0, why
    assert can_s["agree"], why
    assert s["published"]["/eha/state"] > 0
    assert all(s["bag_counts"].get(t) == n for t, n in s["published"].items()), why


@pytest.mark.timing
def test_graph_over_udp_multicast_tracks_in_netns(netns: str, tmp_path: Path) -> None:
    """The CAN graph's tracking over 2-3 s, a measurement of the machine's 1 kHz scheduling: 10 s runs
    measured 0.017-0.078 mm on an idle 2-core VM, 0.16-2.0 mm without the idle-state bound; one 50 ms
    0 mA burst costs ~0.2 mm over a 1 s window, so 0.5 mm fails a starved or broken loop, not one stall."""
    s = _can_run(netns, tmp_path, 3.0)
    assert s["rms_err_mm"] < 0.5, json.dumps(s["can"])


@pytest.mark.parametrize("chain_io", [True, False], ids=["chain_io", "io_child"])
def test_killed_chain_leaves_the_valve_at_zero_in_netns(netns: str, tmp_path: Path, chain_io: bool) -> None:
    """SIGKILL of the composed chain (bridge, DOB, controller in one process); the run fails and says which
    process died. The time from the kill to 0 mA is `./eha.sh bench`'s chain_kill_zero figure (the same
    trial), not asserted here.

    - I/O child: it settles the bus at 0 mA, then disables the driver.
    - chain_io (the chain's thread sends VALVE_CMD): the frames end with the chain and the driver's own
      watchdog applies 0 mA, which its DRIVER_STATUS frames report."""
    overlay = tmp_path / "io.yaml"
    overlay.write_text(f"can_bridge_node:\n  ros__parameters:\n    chain_io: {str(chain_io).lower()}\n")
    trial = netns_tools.kill_trial(netns, tmp_path / "kill.d", str(overlay))
    assert trial.returncode == 1 and "chain_node exited with code -9" in trial.stderr, trial.stderr
    assert any(r[1] != 0.0 for r in trial.before)  # the chain was driving the valve
    assert trial.child_settled() != chain_io, trial.after[-5:]
    assert trial.safe(), (trial.after[-5:], trial.status_after[-5:])
    # chain_io: safe() holds when the driver's reports say 0 mA with its watchdog from after the last VALVE_CMD
    # the bus carried to the end of the watch, HOLD_S after the kill at least
    assert trial.status_after and trial.status_after[-1][0] - trial.t_kill >= netns_tools.HOLD_S
    if not chain_io:
        # the I/O child's watchdog (no command for watchdog_timeout) or its pipe's end (the kernel closes a
        # dead process's files after unmapping its memory: 9 ms once for the chain), whichever comes first,
        # settles the bus at 0 mA for good, and the child's last frames disable the driver (neutral)
        assert trial.settled_index() < len(trial.after) - 1  # more than the one last frame: a held 0 mA


def test_bridge_node_rides_through_rig_bus_off_in_netns(netns: str, tmp_path: Path) -> None:
    """Bridge node and emulator processes; the emulator goes bus-off for 0.3 s; the bridge resumes."""
    group = netns_tools.group()
    emu_json, br_json, br_log = tmp_path / "emu.json", tmp_path / "bridge.json", tmp_path / "bridge.log"
    env = {**netns_tools.env(), "ROS_DOMAIN_ID": str(100 + os.getpid() % 100)}
    with open(br_log, "w") as log:
        br = subprocess.Popen(["ip", "netns", "exec", netns, str(BIN / "can_bridge_node"), "--ros-args",
                               "-p", "interface:=udp_multicast", "-p", f"channel:={group}",
                               "-p", f"summary_path:={br_json}"], env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60.0
        while "CAN bridge on" not in br_log.read_text():  # started (bus open, I/O thread running)
            assert br.poll() is None and time.monotonic() < deadline, br_log.read_text()
            time.sleep(0.1)
        emu = subprocess.run(["ip", "netns", "exec", netns, str(BIN / "rig_emulator"), "--can-interface",
                              "udp_multicast", "--can-channel", group, "--duration", "3", "--bus-off", "1.0:0.3",
                              "--summary", str(emu_json)], env=env, capture_output=True, text=True, timeout=60)
        assert emu.returncode == 0, emu.stderr
    finally:
        br.send_signal(signal.SIGINT)
        br.wait(timeout=30)
    c = json.loads(br_json.read_text())["can"]
    assert c["sensor_timeouts"] >= 1 and c["driver_bus_off_reports"] == 1, c
    assert c["rx_encoder"] > 1000 and c["states"] > 1000 and c["bus_open"] is False  # closed at shutdown
    assert c["lost_encoder"] > 0  # the outage shows in the counters (300 frames, modulo 16)
    e = json.loads(emu_json.read_text())
    assert e["bus_off_events"] == 1 and e["valve_cmds"] > 1000 and e["lost_rx_bus_off"] > 200


def test_can_mode_gives_dob_and_controller_the_chain_priority():
    """`./eha.sh run --mode can`: DOB and controller get can_bridge_node's chain_rt_priority (docs/rig.md)."""
    import argparse

    from eha_control.tools import can_run
    from eha_control.tools.graph import run_params

    args = argparse.Namespace(case="4", params=None, realtime=True, duration=1.0, can_interface="virtual",
                              can_channel="x")
    params = run_params(args)
    assert params["controller_node"]["rt_priority"] > 0  # the sim graph's default
    params["can_bridge_node"]["chain_rt_priority"] = 0
    reason = can_run.prepare(args, params)
    assert reason and "in-process" in reason  # virtual cannot reach an emulator: refused with the reason
    assert params["dob_node"]["rt_priority"] == params["controller_node"]["rt_priority"] == 0
