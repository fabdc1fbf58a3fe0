"""Message stamps and sample values (ROS-free, duck-typed): Time and Duration in ns, finiteness, the values of a
/eha/state sample."""
from __future__ import annotations

import math
from typing import Any

from eha_control.bag import cdr


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time or Duration (anything with sec and nanosec) in ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def set_stamp(stamp: Any, ns: int) -> None:
    """Set a builtin_interfaces/Time (sec, nanosec) to `ns` [ns]."""
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)


def finite(*vals: float) -> bool:
    """True if every value is finite (no NaN, no inf)."""
    return all(math.isfinite(v) for v in vals)


def state_values(data: bytes) -> tuple[int, tuple[float, float, float] | None]:
    """(header.stamp [ns], (x1, x2, effort)) of a /eha/state JointState's CDR bytes; the values are
    None when a field is missing or non-finite (stamp -1 when the bytes are malformed)."""
    try:
        t_ns, x1, x2, effort = cdr.joint_state(data)
    except cdr.CdrError:
        return -1, None
    if x1 is None or x2 is None or effort is None or not finite(x1, x2, effort):
        return t_ns, None
    return t_ns, (x1, x2, effort)
