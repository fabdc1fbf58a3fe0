"""Pre-serialized messages for hot publishers: patch a few fields of CDR bytes instead of building a message.

Why: rclpy converts a Python message to C on every `publish` (for a JointState with its string and
sequence fields several times the cost of publishing ready bytes); `Publisher.publish(bytes)`
hands serialized bytes to the middleware unchanged. A template is serialized once by rclpy itself
(so the layout, alignment and byte order are whatever this rmw writes), the offsets of the patched
fields are found by serializing marker values, and each message is a copy with those fields packed
in. The result is checked against rclpy's own serialization in test/test_cdr_templates.py and test/test_cdr.py.
"""
from __future__ import annotations

import struct

from rclpy.serialization import serialize_message

_F64 = struct.Struct("<d")
_NS_PER_S = 1_000_000_000
# Distinct marker values whose encodings occur exactly once in a template (found at build time).
_MARKERS = (1.2345678901234567e-3, -7.654321098765432e5, 3.1415926535897931e7)
_SEC_MARK, _NSEC_MARK = 0x5EC1A55E, 0x0ABCDEF1


def _find(data: bytes, pattern: bytes) -> int:
    at = data.find(pattern)
    if at < 0 or data.find(pattern, at + 1) >= 0:
        raise ValueError("marker not found exactly once in the serialized template")
    return at


class JointStateCdr:
    """sensor_msgs/JointState with one joint: header.stamp, position/velocity/effort[0] patched per message."""

    def __init__(self, name: str) -> None:
        from sensor_msgs.msg import JointState

        msg = JointState(name=[name], position=[_MARKERS[0]], velocity=[_MARKERS[1]], effort=[_MARKERS[2]])
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SEC_MARK, _NSEC_MARK
        data = serialize_message(msg)
        if data[1] != 1:
            raise ValueError("expected little-endian CDR from rclpy")
        self._stamp = _find(data, struct.pack("<iI", _SEC_MARK, _NSEC_MARK))
        p, v, e = (_find(data, _F64.pack(m)) for m in _MARKERS)  # three separate float64[] sequences
        self._offsets = (p, v, e)
        self._buf = bytearray(data)
        self._pack_stamp = struct.Struct("<iI").pack_into

    def serialize(self, stamp_ns: int, position: float, velocity: float, effort: float) -> bytes:
        """CDR bytes of the JointState with these stamp [ns] and values."""
        buf = self._buf
        sec, nsec = divmod(int(stamp_ns), _NS_PER_S)
        self._pack_stamp(buf, self._stamp, sec, nsec)
        p, v, e = self._offsets
        _F64.pack_into(buf, p, position)
        _F64.pack_into(buf, v, velocity)
        _F64.pack_into(buf, e, effort)
        return bytes(buf)


class Float64Cdr:
    """std_msgs/Float64: data patched per message."""

    def __init__(self) -> None:
        from std_msgs.msg import Float64

        data = serialize_message(Float64(data=_MARKERS[0]))
        if data[1] != 1:
            raise ValueError("expected little-endian CDR from rclpy")
        self._at = _find(data, _F64.pack(_MARKERS[0]))
        self._buf = bytearray(data)

    def serialize(self, value: float) -> bytes:
        """CDR bytes of Float64(data=value)."""
        _F64.pack_into(self._buf, self._at, value)
        return bytes(self._buf)


class WrenchStampedCdr:
    """geometry_msgs/WrenchStamped: header.stamp and wrench.force.x patched per message (the rest 0)."""

    def __init__(self, frame_id: str) -> None:
        from geometry_msgs.msg import WrenchStamped

        msg = WrenchStamped()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SEC_MARK, _NSEC_MARK
        msg.wrench.force.x = _MARKERS[0]
        data = serialize_message(msg)
        if data[1] != 1:
            raise ValueError("expected little-endian CDR from rclpy")
        self._stamp = _find(data, struct.pack("<iI", _SEC_MARK, _NSEC_MARK))
        self._fx = _find(data, _F64.pack(_MARKERS[0]))
        self._buf = bytearray(data)
        self._pack_stamp = struct.Struct("<iI").pack_into

    def serialize(self, stamp_ns: int, force_x: float) -> bytes:
        """CDR bytes of the WrenchStamped with this stamp [ns] and force.x [N]."""
        sec, nsec = divmod(int(stamp_ns), _NS_PER_S)
        self._pack_stamp(self._buf, self._stamp, sec, nsec)
        _F64.pack_into(self._buf, self._fx, force_x)
        return bytes(self._buf)


class JointTrajectoryCdr:
    """trajectory_msgs/JointTrajectory, one joint, `n_points` points `period_ns` apart from time_from_start 0:
    header.stamp and each point's position, velocity and acceleration patched per message."""

    def __init__(self, joint: str, n_points: int, period_ns: int) -> None:
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        if n_points < 1:
            raise ValueError("n_points must be >= 1")
        msg = JointTrajectory(joint_names=[joint])
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SEC_MARK, _NSEC_MARK
        # markers: distinct, exactly representable, never equal to a time_from_start pattern
        marks = [[_MARKERS[j] * (1.0 + (i + 1) * 2.0**-20) for j in range(3)] for i in range(n_points)]
        for i, (x, v, a) in enumerate(marks):
            dns = i * period_ns
            msg.points.append(JointTrajectoryPoint(positions=[x], velocities=[v], accelerations=[a],
                                                   time_from_start=Duration(sec=dns // _NS_PER_S,
                                                                            nanosec=dns % _NS_PER_S)))
        data = serialize_message(msg)
        if data[1] != 1:
            raise ValueError("expected little-endian CDR from rclpy")
        self.n_points = n_points
        self._stamp = _find(data, struct.pack("<iI", _SEC_MARK, _NSEC_MARK))
        self._x = [_find(data, _F64.pack(m[0])) for m in marks]
        self._v = [_find(data, _F64.pack(m[1])) for m in marks]
        self._a = [_find(data, _F64.pack(m[2])) for m in marks]
        self._buf = bytearray(data)
        self._pack_stamp = struct.Struct("<iI").pack_into

    def serialize(self, stamp_ns: int, x: list[float], v: list[float], a: list[float]) -> bytes:
        """CDR bytes of the trajectory with this stamp [ns] and the points' x1d, x1d', x1d''."""
        if not len(x) == len(v) == len(a) == self.n_points:
            raise ValueError(f"expected {self.n_points} points")
        buf, pack = self._buf, _F64.pack_into
        sec, nsec = divmod(int(stamp_ns), _NS_PER_S)
        self._pack_stamp(buf, self._stamp, sec, nsec)
        for at, val in zip(self._x, x):
            pack(buf, at, val)
        for at, val in zip(self._v, v):
            pack(buf, at, val)
        for at, val in zip(self._a, a):
            pack(buf, at, val)
        return bytes(buf)
