"""The live tools against a running realtime graph: the Foxglove WebSocket view (a real client over TCP
on loopback), `./eha.sh param` and `./eha.sh topic` (real processes over real DDS)."""
from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from websockets.sync.client import connect

from eha_control.bag.mcap_io import message_class, message_definition, read_messages
from eha_control.bag.mcap_io import type_name_of as type_name
from eha_control.config import load_params, write_params
from eha_control.tools.graph import GRAPH, compose, run_params, start_graph, stop
from eha_control.tools.live_probe import OP_MESSAGE_DATA, SUBPROTOCOL
from eha_control.topics import RECORDED_TOPICS

TOPICS = {t: message_class(name) for t, name in RECORDED_TOPICS.items()}  # the recorded topics' message classes

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

REPO = Path(__file__).resolve().parent.parent
N_STATES = 500  # /eha/state messages the client decodes
GUARD_S = 120.0  # hang guard for each wait below: a starved machine is slow, not wrong [s]
DESIGN_GUARD_S = 300.0  # ... for a live design (spawning its worker imports for seconds on a starved machine) [s]
ENV = {**os.environ, "EHA_DOMAIN_GIVEN": "1"}  # the tools use this test's ROS_DOMAIN_ID


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args: str, timeout: float = GUARD_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eha_control.tools.cli", *args], env=ENV, capture_output=True,
                          text=True, timeout=timeout, cwd=REPO)


def _main(capsys, code: int, *args: str) -> tuple[str, str]:
    """The CLI's entry point in this process: its exit code must be `code`; (stdout, stderr)."""
    from eha_control.tools.cli import main

    capsys.readouterr()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EHA_DOMAIN_GIVEN", "1")
        rc = main(list(args))
    out, err = capsys.readouterr()
    assert rc == code, (args, out, err)
    return out, err


@pytest.fixture()
def live_graph(tmp_path):
    """`./eha.sh run --realtime --compose --live` with the plant running until stopped, recording.

    Composed: the separate processes' graph takes most of a 2-core machine (measured alone, 2026-12-21: plant
    0.60, controller 0.51, DOB 0.35, recorder 0.22, reference 0.10, live 0.09 core), which starved the tools'
    own processes (a `topic list` took 93 s) and, beside the suite's other worker, the graph itself. The tools
    reach a member node as they reach a node of its own (test_chain_realtime checks that as well)."""
    args = argparse.Namespace(case="4", realtime=True, duration=1.0, params=None)
    params = run_params(args)
    params["plant_node"]["duration"] = 0.0
    # a gain change takes effect when the damping designed for it is done: the design worker at its default
    # nice 19 beside two busy loops had not finished in 120 s (the tools are what is tested here)
    params["controller_node"]["design_nice"] = 0
    port = _free_port()
    params["live_node"]["port"] = port
    bag = tmp_path / "live.mcap"
    nodes = compose(params, (*GRAPH, "live_node"), tmp_path, False, bag)
    pfile = tmp_path / "params.yaml"
    write_params(params, pfile)
    procs = start_graph(pfile, tmp_path, bag, False, nodes=nodes, log_level="info")
    yield procs, port, bag, tmp_path
    stop(procs, tuple(n for n in procs if n != "recorder_node"))
    stop(procs, ("recorder_node",))


def _connect(port: int):
    t_end = time.monotonic() + GUARD_S
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5)
        except OSError:
            assert time.monotonic() < t_end, "the live server never accepted a connection"
            time.sleep(0.2)


def _channels(ws) -> dict[str, dict]:
    """The advertised channels by topic, once every topic of the run is advertised."""
    chans: dict[str, dict] = {}
    t_end = time.monotonic() + GUARD_S
    while not set(TOPICS) <= set(chans):
        msg = ws.recv(timeout=GUARD_S)
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "advertise":
                chans.update({c["topic"]: c for c in m["channels"]})
        assert time.monotonic() < t_end, f"advertised only {sorted(chans)}"
    return chans


def _states(ws, channel_id: int) -> list[tuple[int, tuple[float, float, float]]]:
    """Subscribe to /eha/state and decode N_STATES messages with rclpy's deserializer: (stamp, x1, x2, f)."""
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel_id}]}))
    out = []
    while len(out) < N_STATES:
        msg = ws.recv(timeout=GUARD_S)
        if isinstance(msg, bytes) and msg[0] == OP_MESSAGE_DATA:
            sub_id, _log_ns = struct.unpack_from("<IQ", msg, 1)
            assert sub_id == 7
            st = deserialize_message(msg[13:], JointState)
            out.append((st.header.stamp.sec * 1_000_000_000 + st.header.stamp.nanosec,
                        (st.position[0], st.velocity[0], st.effort[0])))
    return out


def _wait_for_k3(value: float) -> None:
    """Until the controller's diagnostics (which the recorder records) carry K3 = value: the gains in use,
    swapped in when the damping designed for them is done (in the controller's worker process)."""
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("live_test_diag", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen: list[str] = []

    def on_diag(msg: DiagnosticArray) -> None:
        seen.extend(kv.value for st in msg.status if st.name == "eha/controller" for kv in st.values
                    if kv.key == "K3")
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    try:
        t_end = time.monotonic() + DESIGN_GUARD_S
        while not seen or float(seen[-1]) != value:
            ex.spin_once(timeout_sec=0.1)
            assert time.monotonic() < t_end, f"controller diagnostics K3: {seen[-5:]}"
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_live_view_param_and_topic_tools_on_a_running_graph(live_graph, tmp_path, capsys):
    procs, port, bag, run_dir = live_graph
    # --- the Foxglove view: every topic advertised with its ros2msg schema; /eha/state decoded
    with _connect(port) as ws:
        chans = _channels(ws)
        for topic, cls in TOPICS.items():
            c = chans[topic]
            assert (c["encoding"], c["schemaEncoding"], c["schemaName"]) == ("cdr", "ros2msg", type_name(cls))
            assert c["schema"] == message_definition(type_name(cls))
        states = _states(ws, chans["/eha/state"]["id"])
    stamps = [t for t, _ in states]
    assert stamps == sorted(set(stamps))  # in order, none twice
    # --- parameters from the shell: a change the node accepts, one it refuses with its reason (the first
    # as its own process, the rest through the same entry point in this one: on two cores beside a FIFO
    # graph, each process's start-up took 6-25 s)
    r = _cli("param", "set", "controller_node", "K3", "20")
    assert r.returncode == 0 and "K3 = 20.0" in r.stdout, r.stderr
    out, err = _main(capsys, 1, "param", "set", "controller_node", "K3", "-1")
    assert "refused" in err and "K3" in err, err
    assert _main(capsys, 0, "param", "get", "controller_node", "K3")[0].strip() == "20.0"
    _wait_for_k3(20.0)
    dumped = tmp_path / "dump.yaml"
    _main(capsys, 0, "param", "dump", "controller_node", str(dumped))
    assert load_params(str(dumped))["controller_node"]["K3"] == 20.0  # what `./eha.sh run --params` reads
    assert "K3" in _main(capsys, 0, "param", "list", "controller_node")[0].split()
    edited = yaml.safe_load(dumped.read_text())
    edited["controller_node"]["ros__parameters"]["K3"] = 25.0
    (tmp_path / "edited.yaml").write_text(yaml.safe_dump(edited))
    out, _ = _main(capsys, 0, "param", "load", "controller_node", str(tmp_path / "edited.yaml"))
    assert "1 parameters changed" in out, out  # the rest, fixed ones included, already as in the file
    assert _main(capsys, 0, "param", "get", "controller_node", "K3")[0].strip() == "25.0"
    # --- topics from the shell
    out, err = _main(capsys, 0, "topic", "list")
    assert "/eha/state [sensor_msgs/msg/JointState]" in out, out + err
    r = _cli("topic", "hz", "/eha/state", "--duration", "3")
    assert r.returncode == 0 and "average rate:" in r.stdout, r.stdout + r.stderr
    stop(procs, tuple(procs))
    assert all(p.returncode == 0 for p in procs.values()), {n: p.returncode for n, p in procs.items()}
    # what the client decoded is what the graph published, bit for bit, in order (a view starved by a
    # loaded machine may lose some: the live node counts what its queue lost)
    recorded = []
    k3: list[float] = []
    live_diag: list = []
    for topic, _t, _log, msg in read_messages(bag, topics=["/eha/state", "/diagnostics"]):
        if topic == "/eha/state":
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if stamps[0] <= t <= stamps[-1]:
                recorded.append((t, (msg.position[0], msg.velocity[0], msg.effort[0])))
        else:
            k3 += [float(kv.value) for st in msg.status if st.name == "eha/controller" for kv in st.values
                   if kv.key == "K3"]
            live_diag += [st for st in msg.status if st.name == "eha/live"]
    by_stamp = dict(recorded)
    assert all(by_stamp[t] == v for t, v in states if t in by_stamp), "a decoded state differs from the recorded one"
    # a state the bag lacks is one the recorder lost, counted: on a starved machine (the suite's other worker busy
    # beside this realtime graph for minutes) its reader fell more than its writer's history behind, and the
    # plant's published count says so (`./eha.sh run` exits 3 on it)
    missing = sum(t not in by_stamp for t, _ in states)
    published = json.loads((run_dir / "plant_node.json").read_text())["published"]["/eha/state"]
    received = json.loads((run_dir / "recorder_node.json").read_text())["received"]["/eha/state"]
    assert missing < len(states) and (missing == 0 or published - received >= missing), (missing, published, received)
    summary = json.loads((run_dir / "live_node.json").read_text())
    assert k3[0] != 20.0 and 20.0 in k3  # the change, visible in the bag
    assert summary["sent"]["/eha/state"] >= N_STATES
    assert live_diag  # the live node's own diagnostics (sent and lost per topic) are in the bag
    assert summary["dropped"]["/diagnostics"] == 0  # several writers: no loss is inferred from their numbers
    assert yaml.safe_load(dumped.read_text())["controller_node"]["ros__parameters"]["K3"] == 20.0


def test_foxglove_layout_file_is_the_generated_layout():
    """config/foxglove_layout.json is what eha_control.tools.layout builds (python -m ... rewrites it),
    and every topic its panels plot is one the live view serves (or its user script's output)."""
    import re

    from eha_control.tools.layout import ERROR_TOPIC, LAYOUT_FILE, layout_json

    text = LAYOUT_FILE.read_text()
    assert text == layout_json()
    paths = re.findall(r'"value":"(/[^".\[]+)', text)
    assert paths and set(paths) <= set(TOPICS) | {ERROR_TOPIC}, paths
