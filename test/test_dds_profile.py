"""config/fastdds.xml reaches the DDS participant of a node process (real DDS, two processes).

The visible effect of its 0.1 s heartbeat: a reliable writer's `wait_for_all_acked` returns within
about one heartbeat, because readers acknowledge in answer to heartbeats. With Fast DDS's default
3 s period the wait ends at a uniformly random point of 0-3 s (measured 0.68-3.0 s), so three
rounds all under 0.5 s would happen by chance with probability (1/6)^3 < 0.5 %.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from eha_control.config import config_file
from eha_control.nodes.qos import FASTDDS_PROFILES_ENV

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

WRITER = """
import sys, time, rclpy
from rclpy.duration import Duration
from std_msgs.msg import Float64
from eha_control.nodes.qos import EHA_QOS, FASTDDS_PROFILES_ENV, use_fastdds_profiles
import os
use_fastdds_profiles()  # what runner.run does before rclpy.init
print("profile", os.environ[FASTDDS_PROFILES_ENV], flush=True)
rclpy.init()
n = rclpy.create_node("profile_writer")
pub = n.create_publisher(Float64, "/profile_test", EHA_QOS)
t0 = time.monotonic()
while pub.get_subscription_count() < 1:
    assert time.monotonic() - t0 < 20, "no reader"
    time.sleep(0.02)
time.sleep(0.5)
for r in range(3):
    for i in range(100):
        pub.publish(Float64(data=float(i)))
    t = time.monotonic()
    ok = pub.wait_for_all_acked(Duration(seconds=5))
    print("acked", ok, round(time.monotonic() - t, 3), flush=True)
    time.sleep(0.37)  # not a multiple of the heartbeat period
"""

READER = """
import time, rclpy
from std_msgs.msg import Float64
from eha_control.nodes.qos import EHA_QOS
rclpy.init()
n = rclpy.create_node("profile_reader")
got = []
n.create_subscription(Float64, "/profile_test", lambda m: got.append(m.data), EHA_QOS)
end = time.monotonic() + 25
while time.monotonic() < end and len(got) < 300:
    rclpy.spin_once(n, timeout_sec=0.05)
print("got", len(got), flush=True)
"""


def test_node_processes_load_the_fastdds_profile():
    env = {k: v for k, v in os.environ.items() if k != FASTDDS_PROFILES_ENV}
    reader = subprocess.Popen([sys.executable, "-c", READER], env=env, stdout=subprocess.PIPE, text=True)
    writer = subprocess.run([sys.executable, "-c", WRITER], env=env, capture_output=True, text=True, timeout=60)
    out, _ = reader.communicate(timeout=30)
    assert writer.returncode == 0, writer.stderr
    lines = writer.stdout.splitlines()
    assert lines[0] == f"profile {config_file('fastdds.xml')}"
    waits = [line.split() for line in lines if line.startswith("acked")]
    assert len(waits) == 3 and all(w[1] == "True" for w in waits), lines
    assert all(float(w[2]) < 0.5 for w in waits), lines  # heartbeat 0.1 s, not Fast DDS's 3 s
    assert out.strip() == "got 300"  # reliable: everything arrived
