"""eha_control.bag.cdr against rclpy's own serialization (the bytes a raw subscription delivers)."""
from __future__ import annotations

import math
import struct

import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from eha_control.bag import cdr


@pytest.mark.parametrize("frame_id,names", [("", ["piston"]), ("p", []), ("base_link_x", ["a", "bb", "ccc"]),
                                            ("abc", ["piston"])])
@pytest.mark.parametrize("n", [0, 1, 3])
def test_joint_state(frame_id, names, n):
    m = JointState(name=names, position=[0.0123 + i for i in range(n)], velocity=[-1.5e-3 - i for i in range(n)],
                   effort=[4.25e3 * (i + 1) for i in range(n)])
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 345_678_901
    t, x1, x2, f = cdr.joint_state(serialize_message(m))
    assert t == 12_345_678_901
    if n:
        assert (x1, x2, f) == (m.position[0], m.velocity[0], m.effort[0])
    else:
        assert (x1, x2, f) == (None, None, None)


def test_joint_state_uneven_arrays_and_nan():
    m = JointState(name=["piston"], position=[1.0], velocity=[], effort=[math.nan, 2.0])
    _, x1, x2, f = cdr.joint_state(serialize_message(m))
    assert x1 == 1.0 and x2 is None and math.isnan(f)


def test_wrench_and_float64_and_stamp():
    w = WrenchStamped()
    w.header.frame_id = "piston"
    w.header.stamp.sec, w.header.stamp.nanosec = 3, 7
    w.wrench.force.x = -17.25
    w.wrench.torque.z = 9.0
    assert cdr.wrench_stamped_force_x(serialize_message(w)) == (3_000_000_007, -17.25)
    assert cdr.float64(serialize_message(Float64(data=-3.75))) == -3.75
    c = Clock()
    c.clock.sec, c.clock.nanosec = 5, 999
    assert cdr.stamp_ns(serialize_message(c)) == 5_000_000_999


def test_big_endian():
    assert cdr.float64(b"\x00\x00\x00\x00" + struct.pack(">d", 2.5)) == 2.5
    assert cdr.stamp_ns(b"\x00\x00\x00\x00" + struct.pack(">iI", 1, 2)) == 1_000_000_002


@pytest.mark.parametrize("bad", [b"", b"\x00\x01", b"\x07\x01\x00\x00" + bytes(8), b"\x00\x01\x00\x00\x01"])
def test_malformed_rejected(bad):
    with pytest.raises(cdr.CdrError):
        cdr.float64(bad)
    with pytest.raises(cdr.CdrError):
        cdr.joint_state(bad)


def test_truncated_joint_state_rejected():
    data = serialize_message(JointState(name=["piston"], position=[1.0], velocity=[2.0], effort=[3.0]))
    for cut in (8, 20, len(data) - 4):
        with pytest.raises(cdr.CdrError):
            cdr.joint_state(data[:cut])


def test_templates_equal_rclpy_serialization():
    """The pre-serialized publishers (plant, DOB, CAN bridge) send what rclpy would (CDR padding
    bytes are unspecified, so the messages are compared after rclpy deserializes them)."""
    from rclpy.serialization import deserialize_message

    from eha_control.bag.cdr_templates import Float64Cdr, JointStateCdr, WrenchStampedCdr

    js, w, f = JointStateCdr("piston"), WrenchStampedCdr("piston"), Float64Cdr()
    for t_ns, a, b, c in ((0, 0.0, 0.0, 0.0), (12_345_678_901, 1.5e-3, -0.25, 163.0), (7, 1e300, -1e-300, 2.0)):
        m = JointState(name=["piston"], position=[a], velocity=[b], effort=[c])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        assert deserialize_message(js.serialize(t_ns, a, b, c), JointState) == m
        ws = WrenchStamped()
        ws.header.frame_id = "piston"
        ws.header.stamp = m.header.stamp
        ws.wrench.force.x = b
        assert deserialize_message(w.serialize(t_ns, b), WrenchStamped) == ws
        assert cdr.wrench_stamped_force_x(w.serialize(t_ns, b)) == (t_ns, b)
        assert deserialize_message(f.serialize(c), Float64) == Float64(data=c)


def _trajectory(n: int, frame_id: str = "", names: tuple[str, ...] = ("piston",), period_ns: int = 1_000_000):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    m = JointTrajectory(joint_names=list(names))
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 1765690000, 123_456_789
    for i in range(n):
        dns = i * period_ns
        m.points.append(JointTrajectoryPoint(positions=[1e-3 * i, 9.0], velocities=[-0.5 * i], accelerations=[2.0 + i],
                                             effort=[1.0] * (i % 2),
                                             time_from_start=Duration(sec=dns // 10**9, nanosec=dns % 10**9)))
    return m


@pytest.mark.parametrize("n,frame_id,names", [(2, "", ("piston",)), (17, "base", ("piston", "b")), (5, "xy", ())])
def test_joint_trajectory(n, frame_id, names):
    """The controller's reference decoder reads what rclpy writes (point times exact in ns)."""
    m = _trajectory(n, frame_id, names, period_ns=700_000_001)
    tp = cdr.joint_trajectory(serialize_message(m))
    assert tp.stamp_ns == 1765690000_123_456_789
    assert tp.tfs_ns == [i * 700_000_001 for i in range(n)]
    assert tp.x == [p.positions[0] for p in m.points] and tp.v == [p.velocities[0] for p in m.points]
    assert tp.a == [p.accelerations[0] for p in m.points]


def test_joint_trajectory_rejects_missing_fields_and_truncation():
    m = _trajectory(3)
    m.points[1].velocities = []
    with pytest.raises(cdr.CdrError):
        cdr.joint_trajectory(serialize_message(m))
    data = serialize_message(_trajectory(3))
    for cut in (10, 40, len(data) // 2):
        with pytest.raises(cdr.CdrError):
            cdr.joint_trajectory(data[:cut])


def test_trajectory_template_equals_rclpy_serialization():
    """reference_node's pre-serialized 17-point trajectory is the message rclpy would send."""
    from builtin_interfaces.msg import Duration
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from eha_control.bag.cdr_templates import JointTrajectoryCdr

    n, period = 17, 1_000_000
    t = JointTrajectoryCdr("piston", n, period)
    t.serialize(1, [9.0] * n, [9.0] * n, [9.0] * n)  # a previous message leaves nothing behind
    x, v, a = [1e-3 * i for i in range(n)], [-0.25 * i for i in range(n)], [1e300 / (i + 1) for i in range(n)]
    data = t.serialize(12_345_678_901, x, v, a)
    ref = JointTrajectory(joint_names=["piston"])
    ref.header.stamp.sec, ref.header.stamp.nanosec = 12, 345_678_901
    ref.points = [JointTrajectoryPoint(positions=[x[i]], velocities=[v[i]], accelerations=[a[i]],
                                       time_from_start=Duration(sec=0, nanosec=i * period)) for i in range(n)]
    assert deserialize_message(data, JointTrajectory) == ref
    assert cdr.joint_trajectory(data) == (12_345_678_901, [i * period for i in range(n)], x, v, a)
    with pytest.raises(ValueError):
        t.serialize(0, x[:-1], v, a)
