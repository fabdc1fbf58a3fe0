"""Decoders for the hot /eha messages straight from their CDR bytes (ROS-free, struct only).

Why: turning a received JointState into a Python message object costs about a quarter of the
controller's CPU on the measured VM (py-spy: `joint_state__convert_to_py` and the message
classes' `__init__`), and the nodes need three numbers of it. A raw subscription gives the CDR
bytes (XCDR1, as rmw_fastrtps writes them); these functions read the fields the nodes use, for
either byte order, and are tested against rclpy's own serialization (test/test_cdr.py).

Offsets are aligned relative to the end of the 4-byte encapsulation header, as CDR requires.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

_HDR = 4  # encapsulation header: 0x00, 0x00 (big endian) or 0x01 (little endian), options (2 bytes)
_U32 = {False: struct.Struct(">I"), True: struct.Struct("<I")}
_TIME = {False: struct.Struct(">iI"), True: struct.Struct("<iI")}
_F64 = {False: struct.Struct(">d"), True: struct.Struct("<d")}


class CdrError(ValueError):
    """The bytes are not a well-formed message of the expected type."""


def _little(data: bytes) -> bool:
    if len(data) < _HDR or data[0] != 0 or data[1] > 1:
        raise CdrError("not a plain CDR encapsulation")
    return data[1] == 1


def _align(off: int, n: int) -> int:
    rel = off - _HDR
    return off + (-rel % n)


def _skip_string(data: bytes, off: int, le: bool) -> int:
    off = _align(off, 4)
    (n,) = _U32[le].unpack_from(data, off)  # length including the terminating NUL
    end = off + 4 + n
    if end > len(data):
        raise CdrError("string runs past the end")
    return end


def _first_double(data: bytes, off: int, le: bool) -> tuple[float | None, int]:
    """(first element or None if empty, offset after the sequence) of a float64[] at `off`."""
    off = _align(off, 4)
    (n,) = _U32[le].unpack_from(data, off)
    off += 4
    if n == 0:
        return None, off
    off = _align(off, 8)
    end = off + 8 * n
    if end > len(data):
        raise CdrError("sequence runs past the end")
    return _F64[le].unpack_from(data, off)[0], end


def stamp_ns(data: bytes) -> int:
    """header.stamp (or Clock.clock) of a message that starts with a builtin_interfaces/Time [ns]."""
    try:
        sec, nsec = _TIME[_little(data)].unpack_from(data, _HDR)
    except struct.error as exc:
        raise CdrError(f"truncated stamp: {exc}") from None
    return sec * 1_000_000_000 + nsec


def joint_state(data: bytes) -> tuple[int, float | None, float | None, float | None]:
    """sensor_msgs/JointState: (header.stamp [ns], position[0], velocity[0], effort[0]), None where empty."""
    le = _little(data)
    try:
        sec, nsec = _TIME[le].unpack_from(data, _HDR)
        off = _skip_string(data, _HDR + 8, le)  # header.frame_id
        off = _align(off, 4)
        (n_names,) = _U32[le].unpack_from(data, off)
        off += 4
        for _ in range(n_names):
            off = _skip_string(data, off, le)
        x1, off = _first_double(data, off, le)
        x2, off = _first_double(data, off, le)
        f, off = _first_double(data, off, le)
    except struct.error as exc:
        raise CdrError(f"truncated JointState: {exc}") from None
    return sec * 1_000_000_000 + nsec, x1, x2, f


def wrench_stamped_force_x(data: bytes) -> tuple[int, float]:
    """geometry_msgs/WrenchStamped: (header.stamp [ns], wrench.force.x)."""
    le = _little(data)
    try:
        sec, nsec = _TIME[le].unpack_from(data, _HDR)
        off = _align(_skip_string(data, _HDR + 8, le), 8)
        (fx,) = _F64[le].unpack_from(data, off)
    except struct.error as exc:
        raise CdrError(f"truncated WrenchStamped: {exc}") from None
    return sec * 1_000_000_000 + nsec, fx


def float64(data: bytes) -> float:
    """std_msgs/Float64.data."""
    le = _little(data)
    try:
        return _F64[le].unpack_from(data, _HDR)[0]
    except struct.error as exc:
        raise CdrError(f"truncated Float64: {exc}") from None


class TrajectoryPoints(NamedTuple):
    """The fields of a trajectory_msgs/JointTrajectory the controller uses (first joint of each point)."""

    stamp_ns: int  # header.stamp [ns]
    tfs_ns: list[int]  # time_from_start of each point [ns]
    x: list[float]  # positions[0] of each point
    v: list[float]  # velocities[0]
    a: list[float]  # accelerations[0]


def _doubles(data: bytes, off: int, le: bool) -> tuple[int, int, int]:
    """(element count, offset of the first element, offset after) of a float64[] at `off`."""
    off = _align(off, 4)
    (n,) = _U32[le].unpack_from(data, off)
    off += 4
    if n:
        off = _align(off, 8)
    end = off + 8 * n
    if end > len(data):
        raise CdrError("sequence runs past the end")
    return n, off, end


def joint_trajectory(data: bytes) -> TrajectoryPoints:
    """trajectory_msgs/JointTrajectory: stamp, and per point time_from_start and the first position,
    velocity and acceleration (CdrError if a point lacks one)."""
    le = _little(data)
    f64, u32, time_ = _F64[le].unpack_from, _U32[le].unpack_from, _TIME[le].unpack_from
    tfs: list[int] = []
    x: list[float] = []
    v: list[float] = []
    a: list[float] = []
    try:
        sec, nsec = time_(data, _HDR)
        off = _align(_skip_string(data, _HDR + 8, le), 4)  # header.frame_id
        (n_names,) = u32(data, off)
        off += 4
        for _ in range(n_names):
            off = _skip_string(data, off, le)
        off = _align(off, 4)
        (n_points,) = u32(data, off)
        off += 4
        for _ in range(n_points):
            for out in (x, v, a):
                n, first, off = _doubles(data, off, le)
                if n == 0:
                    raise CdrError("a trajectory point lacks a position, velocity or acceleration")
                out.append(f64(data, first)[0])
            _, _, off = _doubles(data, off, le)  # effort
            off = _align(off, 4)
            s_, ns_ = time_(data, off)
            tfs.append(s_ * 1_000_000_000 + ns_)
            off += 8
    except struct.error as exc:
        raise CdrError(f"truncated JointTrajectory: {exc}") from None
    return TrajectoryPoints(sec * 1_000_000_000 + nsec, tfs, x, v, a)
