"""The CAN bridge node (nodes/can_bridge_node.py, param_specs' CAN names): the parameter names against
the codec's map, and the node in-process on a `virtual` bus (topics, live guard parameters, summary)."""
from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from eha_control.canbus.bridge import BridgeConfig
from eha_control.canbus.codec import DEFAULT_NAMES, RigCodec
from eha_control.config import load_params
from eha_control.param_specs import CAN_BRIDGE, CAN_NAME_KEYS, CAN_NAME_PREFIX, EXTRA_DEFAULTS
from eha_sim.rig_emulator import RigEmulator

CODEC = RigCodec()

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)


def test_param_names_cover_the_codec_map() -> None:
    assert set(CAN_NAME_KEYS) == set(DEFAULT_NAMES)
    p = {**EXTRA_DEFAULTS, **load_params()["can_bridge_node"]}
    assert set(CAN_BRIDGE) <= set(p)
    from eha_control.nodes.can_bridge_node import signal_names

    assert signal_names(p) == DEFAULT_NAMES
    assert signal_names({**p, CAN_NAME_PREFIX + "supply_msg": ""})["supply_msg"] is None
    BridgeConfig.from_dict(p)


# ----- the ROS node in-process (virtual bus): topics, live guard parameters, summary ---------------
def test_node_in_process_topics_params_and_summary(tmp_path: Path) -> None:
    import threading

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from eha_control.nodes.can_bridge_node import CanBridgeNode
    from eha_control.nodes.executor import poll_loop
    from eha_control.nodes.qos import EHA_QOS

    ch = f"eha_node_{uuid.uuid4().hex}"
    summary = tmp_path / "bridge.json"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    emu = RigEmulator(emu_bus, {"disturbance_enabled": False}, codec=CODEC)
    emu_thread = threading.Thread(target=emu.run, kwargs={"duration": 30.0}, daemon=True)
    emu_thread.start()
    rclpy.init(args=["--ros-args", "-p", "interface:=virtual", "-p", f"channel:={ch}",
                     "-p", f"summary_path:={summary}"])
    got: dict[str, list] = {"state": [], "applied": [], "diag": []}
    try:
        node = CanBridgeNode()
        test = rclpy.create_node("bridge_test")
        pub = test.create_publisher(Float64, "/eha/valve_current", EHA_QOS)
        test.create_subscription(JointState, "/eha/state", lambda m: (got["state"].append(m),
                                 pub.publish(Float64(data=1.0))), EHA_QOS)
        test.create_subscription(Float64, "/eha/applied_current", lambda m: got["applied"].append(m.data), EHA_QOS)
        test.create_subscription(DiagnosticArray, "/diagnostics", lambda m: got["diag"].append(m), 10)
        ex = SingleThreadedExecutor()  # the test node
        ex.add_node(test)
        spin = threading.Thread(target=ex.spin, daemon=True)
        spin.start()
        node_ex = SingleThreadedExecutor()  # the bridge, driven as common.run drives it
        node_ex.add_node(node)
        stop = threading.Event()
        loop = threading.Thread(target=poll_loop, daemon=True,
                                args=(node.poll, lambda t: node_ex.spin_once(timeout_sec=t), lambda: not stop.is_set()))
        loop.start()

        def wait_for(cond: Callable[[], bool], timeout: float = 15.0) -> bool:
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end:
                time.sleep(0.02)
            return cond()

        for level in ("warn", "info", "error", "info"):  # one node logs at every level, from one method
            node.log(level, f"log check at {level}")
        assert wait_for(lambda: len(got["state"]) > 300 and 1.0 in got["applied"][-50:])
        m = got["state"][-1]
        assert m.name == ["piston"] and abs(m.header.stamp.sec - time.time()) < 5  # system-clock stamps
        # The piston moves out, at most at the 1 mA flow velocity, 13.4 mm/s (the mean averages the
        # undamped hydraulic ringing; in one process the emulator thread and the nodes share the GIL, so a
        # late command trips the 6 ms watchdog now and then: how often, and so how much lower the mean
        # is, depends on the machine: 3.8 mm/s on a loaded one)
        v_mean = sum(x.velocity[0] for x in got["state"][-200:]) / 200
        assert abs(m.effort[0]) < node.A * 21e6 and 0.0 < v_mean < 0.02
        assert wait_for(lambda: any(st.name == "eha/can_bridge" for d in got["diag"] for st in d.status))
        res = node.set_parameters([Parameter("current_limit", value=0.5)])
        assert res[0].successful
        assert wait_for(lambda: got["applied"][-1] == pytest.approx(0.5))
        assert not node.set_parameters([Parameter("interface", value="socketcan")])[0].successful
        stop.set()
        loop.join(timeout=5)
        ex.shutdown()
        node_ex.shutdown()
        spin.join(timeout=5)
        node.on_shutdown()
        node.destroy_node()
        test.destroy_node()
    finally:
        if rclpy.ok():
            rclpy.shutdown()
        emu.stop()
        emu_thread.join(timeout=5)
        emu_bus.shutdown()
    out = json.loads(summary.read_text())
    assert out["node"] == "can_bridge_node" and out["frames"]["valve_sent"] > 300
    assert out["frames"]["lost"] == {"encoder": 0, "pressures": 0, "supply": 0, "status": 0}
    assert out["published"]["/eha/state"] == out["can"]["states"] - out["counts"]["state_before_start"] > 300
    # held back during the 0.5 s start gate (how many reach the node in it is the machine's rate: 87 loaded)
    assert out["counts"]["state_before_start"] > 0
    assert emu.stats["valve_cmds"] == out["frames"]["valve_sent"] and emu.stats["cmd_gaps"] == 0
    assert not emu.cmd_enable  # neutral frames at shutdown
