"""Polled subscriptions (eha_control.nodes.polled) over real DDS: a publisher in another process,
the subscriber node in this one with an executor that must never see the polled messages."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_msgs.msg import Float64

from eha_control.bag import cdr
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

PUBLISHER = """
import sys, time, rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_msgs.msg import Float64
from eha_control.nodes.qos import EHA_QOS
rclpy.init()
n = Node("polled_src")
pubs = [n.create_publisher(Float64, t, EHA_QOS) for t in ("/polled/a", "/polled/b")]
t0 = time.monotonic()
while min(p.get_subscription_count() for p in pubs) < 1:
    assert time.monotonic() - t0 < 20, "no subscriber"
    time.sleep(0.02)
time.sleep(0.3)
for i in range(300):  # a, b, a, b...: one global order across the two topics
    pubs[i % 2].publish(Float64(data=float(i)))
    time.sleep(0.0002)
time.sleep(1.0)
"""


@pytest.fixture()
def node():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    n = Node("polled_test", context=ctx)
    yield n
    n.destroy_node()
    rclpy.shutdown(context=ctx)


def test_polled_take_all_in_publication_order(node):
    inputs = PolledInputs(node)
    got = []
    a = inputs.add(Float64, "/polled/a", EHA_QOS, lambda m, info: got.append(("a", m.data)))
    b = inputs.add(Float64, "/polled/b", EHA_QOS, lambda m, info: got.append(("b", m.data)), raw=True)
    ex = EventsExecutor(context=node.context)
    ex.add_node(node)
    # a wait with nothing published times out
    t = time.monotonic()
    assert not inputs.wait([a, b], 0.05)
    assert 0.04 < time.monotonic() - t < 1.0
    src = subprocess.Popen([sys.executable, "-c", PUBLISHER])
    try:
        assert inputs.wait([a, b], 20.0), "nothing arrived"
        batches = []
        t_end = time.monotonic() + 15.0
        while sum(map(len, batches)) < 300 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)  # the executor runs too, and must not take polled messages
            batches.append(inputs.take_batch())
        assert src.wait(timeout=20) == 0
    finally:
        src.kill()
    batch = [e for bt in batches for e in bt]
    value = {id(e): (e[1].data if e[0] is a else cdr.float64(e[1])) for e in batch}
    # every message exactly once, and the source timestamps give the publication order across topics
    by_source = sorted(batch, key=lambda e: e[2]["source_timestamp"])
    assert [value[id(e)] for e in by_source] == [float(i) for i in range(300)], "lost or duplicated"
    for bt in batches:  # a batch is merged in publication order (two batches may interleave in time)
        ts = [e[2]["source_timestamp"] for e in bt]
        assert ts == sorted(ts)
    for sub in (a, b):  # each topic in publication order
        vals = [value[id(e)] for e in batch if e[0] is sub]
        assert vals == sorted(vals) and len(vals) == 150
    assert all(isinstance(m, bytes) for s, m, _ in batch if s is b)  # raw=True gives the CDR bytes
    infos = [info for _s, _m, info in batch]
    assert all(i["received_timestamp"] >= i["source_timestamp"] > 0 for i in infos)
    assert not got  # take_batch returns the messages, it does not call the handlers
    inputs.destroy()
    assert inputs.subs == []


def test_polled_handlers_and_graph_visibility(node):
    inputs = PolledInputs(node)
    got = []
    inputs.add(Float64, "/polled/c", EHA_QOS, lambda m, info: got.append(m.data))
    pub = node.create_publisher(Float64, "/polled/c", EHA_QOS)
    t_end = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
        time.sleep(0.01)
    assert node.count_subscribers("/polled/c") == 1  # a subscription like any other in the graph
    for i in range(5):
        pub.publish(Float64(data=float(i)))
    t_end = time.monotonic() + 5.0
    while len(got) < 5 and time.monotonic() < t_end:
        inputs.wait(inputs.subs, 0.1)
        inputs.take_all()
    assert got == [0.0, 1.0, 2.0, 3.0, 4.0]
    inputs.destroy()


def test_start_gate_waits_for_matched_readers(node):
    """ready.wait_for_readers: returns once every /eha writer has matched n readers (here: a reader
    created 0.3 s later), and returns False when stopped first."""
    import threading

    from eha_control.nodes.ready import wait_for_readers

    node.create_publisher(Float64, "/eha/gate_test", EHA_QOS)
    node.create_publisher(Float64, "/not_eha/ignored", EHA_QOS)  # only /eha data writers are gated
    t = time.monotonic()
    assert not wait_for_readers(node, 1, lambda: time.monotonic() - t < 0.2)  # no reader: stopped, False
    late = threading.Timer(0.3, lambda: node.create_subscription(Float64, "/eha/gate_test", lambda m: None, EHA_QOS))
    late.start()
    t = time.monotonic()
    assert wait_for_readers(node, 1, lambda: time.monotonic() - t < 20.0)
    assert time.monotonic() - t >= 0.29
    late.join()


def test_plant_waits_for_the_answering_nodes(node, tmp_path):
    """wait_for_answers (eha.sh run): a realtime plant_node publishes no state until DOB, controller and
    reference have announced on /eha/ready (a DOB whose writer matched late answered nothing, and the run
    began with 2.4 s of 0 mA), then starts."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    from eha_control.config import load_params, write_params
    from eha_control.nodes.qos import READY_QOS
    from eha_control.topics import TOPIC_READY

    params = load_params()["plant_node"]
    params.update(lockstep=False, duration=0.0, min_state_subscribers=0, wait_for_recorder=False,
                  wait_for_answers=True, rt_priority=0)
    pfile = tmp_path / "p.yaml"
    write_params({"plant_node": params}, pfile)
    states = []
    node.create_subscription(JointState, "/eha/state", states.append, EHA_QOS)
    for msg_type, topic in ((Float64, "/eha/valve_current"), (WrenchStamped, "/eha/disturbance_estimate"),
                            (JointTrajectory, "/eha/reference")):
        node.create_publisher(msg_type, topic, EHA_QOS)  # the graph the gate also counts
    announce = {r: node.create_publisher(String, TOPIC_READY, READY_QOS) for r in ("dob", "controller", "reference")}
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    proc = subprocess.Popen([str(Path(sys.executable).parent / "plant_node"), "--ros-args",
                             "--params-file", str(pfile)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        announce["dob"].publish(String(data="dob"))
        announce["controller"].publish(String(data="controller"))
        t = time.monotonic()
        while time.monotonic() - t < 4.0:  # start-up + discovery + the 0.5 s settle, twice over
            ex.spin_once(timeout_sec=0.05)
        assert not states, "the plant started before the reference announced"
        announce["reference"].publish(String(data="reference"))
        t = time.monotonic()
        while not states and time.monotonic() - t < 10.0:
            ex.spin_once(timeout_sec=0.05)
        assert states, "the plant never started: " + (proc.terminate() or proc.communicate(timeout=20)[0])
    finally:
        ex.remove_node(node)
        ex.shutdown()
        proc.terminate()
        out = proc.communicate(timeout=20)[0]
    assert "graph ready" in out
