"""The bridge node's pre-serialized messages (bag/cdr_templates.py): rclpy's own bytes."""
from __future__ import annotations

import math

import pytest


@pytest.mark.parametrize("stamp_ns, values", [(0, (0.0, 0.0, 0.0)), (1765690000123456789, (0.0123, -0.5, 1234.5)),
                                              (999_999_999, (-0.05, math.inf, -1e9))])
def test_pre_serialized_state_and_applied_equal_rclpy(stamp_ns: int, values: tuple[float, float, float]) -> None:
    """The bridge node's pre-serialized /eha/state and /eha/applied_current are rclpy's own bytes."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from eha_control.bag import cdr
    from eha_control.bag.cdr_templates import Float64Cdr, JointStateCdr

    js, f64 = JointStateCdr("piston"), Float64Cdr()
    js.serialize(42, 1.0, 2.0, 3.0)  # a previous message leaves nothing behind
    data = js.serialize(stamp_ns, *values)
    ref = JointState(name=["piston"], position=[values[0]], velocity=[values[1]], effort=[values[2]])
    ref.header.stamp.sec, ref.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    assert data == serialize_message(ref)
    assert cdr.joint_state(data) == (stamp_ns, *values)
    assert f64.serialize(values[0]) == serialize_message(Float64(data=values[0]))
    assert cdr.float64(f64.serialize(values[2])) == values[2]
