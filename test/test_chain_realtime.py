"""chain_node in real time (real processes, real DDS): the composed members answer the ROS tools under their
own names, every topic is recorded, and a member's exception leaves the valve at 0 mA while the loop runs on."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from eha_control.bag.mcap_io import read_messages
from eha_control.config import load_params, write_params
from eha_control.tools.graph import GRAPH, compose, plant_started, run_params, run_summary, start_graph, stop

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

REPO = Path(__file__).resolve().parent.parent
GUARD_S = 120.0  # hang guard of each wait: a starved machine is slow, not wrong [s]
ENV = {**os.environ, "EHA_DOMAIN_GIVEN": "1"}  # the tools use this test's ROS_DOMAIN_ID
DURATION_S = 4.0  # the fault run [s]
FAULT_AFTER = 1500  # the DOB raises once it answered this many samples (1.5 s into the run)


def _cli(*args: str, timeout: float = GUARD_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eha_control.tools.cli", *args], env=ENV, capture_output=True,
                          text=True, timeout=timeout, cwd=REPO)


def test_composed_members_answer_the_tools_and_record_everything(tmp_path):
    """A realtime composed graph (running until stopped): param get/set/list reach each member and the chain
    by name, topic list shows the same topics, the node graph has no plant process, and the bag has every
    message that was published."""
    params = run_params(argparse.Namespace(case="4", realtime=True, duration=1.0, params=None))
    params["plant_node"]["duration"] = 0.0
    bag = tmp_path / "rt.mcap"
    nodes = compose(params, GRAPH, tmp_path, lockstep=False, bag=bag)
    assert set(nodes) == {"chain_node"}  # the reference and the recorder are members too
    pfile = tmp_path / "params.yaml"
    write_params(params, pfile)
    t0 = time.monotonic()
    procs = start_graph(pfile, tmp_path, bag, False, nodes=nodes, log_level="info")
    try:
        while not plant_started(tmp_path):
            assert all(p.poll() is None for p in procs.values()) and time.monotonic() - t0 < GUARD_S, \
                (tmp_path / "chain_node.log").read_text()
            time.sleep(0.1)
        r = _cli("param", "get", "dob_node", "KP")
        assert r.returncode == 0 and float(r.stdout) == load_params()["dob_node"]["KP"], r.stderr
        r = _cli("param", "set", "dob_node", "KP", "30")
        assert r.returncode == 0, r.stderr
        assert float(_cli("param", "get", "dob_node", "KP").stdout) == 30.0
        r = _cli("param", "get", "plant_node", "watchdog_timeout")
        assert r.returncode == 0 and float(r.stdout) == load_params()["plant_node"]["watchdog_timeout"], r.stderr
        r = _cli("param", "list", "chain_node")
        assert r.returncode == 0 and "members" in r.stdout.split(), r.stderr
        r = _cli("topic", "list")
        assert r.returncode == 0, r.stderr
        assert {"/eha/state", "/eha/disturbance_estimate", "/eha/valve_current", "/eha/applied_current",
                "/eha/reference", "/diagnostics"} <= set(r.stdout.split()), r.stdout
        time.sleep(1.0)
        assert all(p.poll() is None for p in procs.values())
    finally:
        stop(procs, ("chain_node", "reference_node"))
        stop(procs, ("recorder_node",))
    assert procs["chain_node"].returncode == 0, (tmp_path / "chain_node.log").read_text()[-3000:]
    s = run_summary(bag, tmp_path, 0.0)
    assert s["published"]["/eha/state"] > 1000
    assert all(s["bag_counts"].get(t) == n for t, n in s["published"].items()), s
    chain = json.loads((tmp_path / "chain_node.json").read_text())
    assert chain["fault"] == "" and chain["members"] == ["plant_node", "dob_node", "controller_node", "reference_node",
                                                                   "recorder_node"]


def test_dob_exception_leaves_the_valve_at_zero_and_the_loop_running(tmp_path):
    """The DOB raises 1.5 s in (fault_inject): the controller's last current is 0 mA, published at once; the
    plant's watchdog holds 0 mA; the plant's loop and the recorder run to the end of the run (every state
    is there); /diagnostics says ERROR with the exception; the chain exits 1, so the run fails."""
    pfile = tmp_path / "fault.yaml"
    pfile.write_text(yaml.safe_dump({"chain_node": {"ros__parameters": {"fault_inject": f"dob_node:{FAULT_AFTER}"}}}))
    bag = tmp_path / "fault.mcap"
    r = _cli("run", "--compose", "--realtime", "--duration", str(DURATION_S), "--record", str(bag),
             "--params", str(pfile), "--log-level", "info", timeout=GUARD_S + DURATION_S)
    assert r.returncode == 1 and "chain_node exited with code 1" in r.stderr, r.stderr + r.stdout
    run_dir = tmp_path / "fault.d"
    dob = json.loads((run_dir / "dob_node.json").read_text())
    ctl = json.loads((run_dir / "controller_node.json").read_text())
    plant = json.loads((run_dir / "plant_node.json").read_text())
    assert dob["counts"]["answered"] == FAULT_AFTER
    currents = [m.data for _t, _ty, _log, m in read_messages(bag, topics=["/eha/valve_current"])]
    assert len(currents) == ctl["counts"]["published"] and currents[-1] == 0.0
    # one current per answered sample (the first ones 0 mA: no reference yet), then the fault's 0 mA alone
    assert len(currents) == FAULT_AFTER + 1
    states = list(read_messages(bag, topics=["/eha/state"]))
    assert len(states) == plant["counts"]["state"] == int(DURATION_S * 1000) + 1  # the loop ran to the end
    applied = [m.data for _t, _ty, _log, m in read_messages(bag, topics=["/eha/applied_current"])]
    assert applied[-1] == 0.0 and plant["counts"]["watchdog_trips"] >= 1
    chain = [st for _t, _ty, _log, m in read_messages(bag, topics=["/diagnostics"]) for st in m.status
             if st.name == "eha/chain"]
    assert any(st.level == b"\x02" and "dob_node: InjectedFault" in st.message for st in chain)
    s = json.loads((run_dir / "chain_node.json").read_text())
    assert s["fault"].startswith("dob_node: InjectedFault") and s["counts"]["member_faults"] == 1
