"""chain_node in lockstep (real processes, real DDS): the composed chain computes what the separate
nodes compute, bit for bit, and a member's exception ends the run at 0 mA; bad members are one line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_nodes import ENV, _cli

from eha_control.bag.mcap_io import read_messages
from eha_control.bag.metrics import chain_rows
from eha_control.tools.executables import node_command

DURATION_S = 2.0  # each lockstep run [s simulated]


def _run(bag: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    r = _cli("run", "--case", "4", "--duration", str(DURATION_S), "--record", str(bag), *args)
    summary = bag.parent / (bag.stem + ".d") / "summary.json"
    return r, (json.loads(summary.read_text()) if summary.exists() else {})


def _params(tmp_path: Path, chain: dict) -> Path:
    path = tmp_path / "chain.yaml"
    path.write_text(yaml.safe_dump({"chain_node": {"ros__parameters": chain}}))
    return path


@pytest.fixture(scope="module")
def separate_run(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("separate") / "separate.mcap"
    r, _ = _run(bag)
    assert r.returncode == 0, r.stderr + r.stdout
    return bag


@pytest.mark.parametrize("members", [None, ["plant_node", "dob_node", "controller_node"]],
                         ids=["all-five", "source-dob-controller"])
def test_composed_lockstep_equals_separate_bit_for_bit(tmp_path, separate_run, members):
    """Same states, d_hat and currents as the separate processes, every topic recorded in full, each member
    with its own summary under its own name; the chain's process counted once in the run's CPU time."""
    bag = tmp_path / "composed.mcap"
    extra = ("--params", str(_params(tmp_path, {"members": members}))) if members else ()
    r, s = _run(bag, "--compose", *extra)
    assert r.returncode == 0, r.stderr + r.stdout
    want, got = chain_rows(separate_run), chain_rows(bag)
    for topic in want:
        assert len(got[topic]) == len(want[topic]) == int(DURATION_S * 1000) + 1, topic
        assert got[topic] == want[topic], topic
    run_dir = tmp_path / "composed.d"
    held = members or ["plant_node", "dob_node", "controller_node", "reference_node", "recorder_node"]
    pids = {json.loads((run_dir / f"{n}.json").read_text())["pid"] for n in [*held, "chain_node"]}
    assert len(pids) == 1  # one process
    assert not (run_dir / "plant_node.log").exists()  # no plant process of its own
    chain = json.loads((run_dir / "chain_node.json").read_text())
    assert chain["members"] == held and chain["fault"] == ""
    assert s["cpu_s"] < sum(json.loads(f.read_text())["cpu_s"] for f in run_dir.glob("*_node.json"))


def test_member_exception_in_lockstep_ends_the_run_at_zero_current(tmp_path):
    """The controller's step raises (fault_inject): the chain publishes 0 mA, says why on /diagnostics
    (ERROR, in the bag), ends the lockstep run and exits 1; the bag holds everything published."""
    bag = tmp_path / "fault.mcap"
    r, _ = _run(bag, "--compose", "--log-level", "info",
                "--params", str(_params(tmp_path, {"fault_inject": "controller_node:700"})))
    assert r.returncode == 1, r.stderr + r.stdout
    assert "chain_node exited with code 1" in r.stderr
    currents = [m.data for _t, _ty, _log, m in read_messages(bag, topics=["/eha/valve_current"])]
    assert 0 < len(currents) < int(DURATION_S * 1000)  # the run ended early
    assert currents[-1] == 0.0
    chain = [st for _t, _ty, _log, m in read_messages(bag, topics=["/diagnostics"]) for st in m.status
             if st.name == "eha/chain"]
    assert any(st.level == b"\x02" and "controller_node: InjectedFault" in st.message for st in chain)
    log = (tmp_path / "fault.d" / "chain_node.log").read_text()
    assert "commanding 0 mA" in log and "Traceback" in log  # the stack goes to the log, once


@pytest.mark.parametrize("members, why", [
    (["plant_node", "dob_node"], "must hold one of plant_node | can_bridge_node and dob_node, controller_node"),
    (["plant_node", "dob_node", "controller_node", "live_node"], "are not chain nodes"),
    (["plant_node", "can_bridge_node", "dob_node", "controller_node"], "must hold one of"),
])
def test_bad_members_are_one_line_and_exit_2(tmp_path, members, why):
    """From eha.sh run (before anything starts) and from chain_node itself (ros2 run)."""
    pfile = _params(tmp_path, {"members": members})
    r = _cli("run", "--compose", "--duration", "1", "--record", str(tmp_path / "x.mcap"), "--params", str(pfile))
    assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run([*node_command("chain_node"), "--ros-args", "--params-file", str(pfile)], env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_bad_fault_inject_is_one_line(tmp_path):
    r = subprocess.run([*node_command("chain_node"), "--ros-args", "-p", "fault_inject:=plant_node:3"], env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "fault_inject 'plant_node:3'" in r.stderr and "Traceback" not in r.stderr, r.stderr


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
