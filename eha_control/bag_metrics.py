"""Tracking metrics computed from a bag's raw messages (the run summary and the report use this)."""
from __future__ import annotations

import bisect
import math
from pathlib import Path
from typing import Any

from eha_control.bag import read_messages
from eha_control.reference import jerk_from_points, shift


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def load_series(bag: str | Path) -> dict[str, list]:
    """Time series from the bag: state (t, x1, x2, F), reference (t, Ref), u (log t, u), d_hat (t, d)."""
    out: dict[str, list] = {"state": [], "ref": [], "u": [], "dhat": [], "applied": []}
    for topic, _type, log_ns, msg in read_messages(bag):
        if topic == "/eha/state":
            out["state"].append((_ns(msg.header.stamp), msg.position[0], msg.velocity[0], msg.effort[0]))
        elif topic == "/eha/reference" and len(msg.points) >= 2:
            p0, p1 = msg.points[0], msg.points[1]
            dt = (_ns(p1.time_from_start) - _ns(p0.time_from_start)) * 1e-9
            out["ref"].append((_ns(msg.header.stamp), jerk_from_points(
                p0.positions[0], p0.velocities[0], p0.accelerations[0], p1.accelerations[0], dt)))
        elif topic == "/eha/valve_current":
            out["u"].append((log_ns, msg.data))
        elif topic == "/eha/applied_current":
            out["applied"].append((log_ns, msg.data))
        elif topic == "/eha/disturbance_estimate":
            out["dhat"].append((_ns(msg.header.stamp), msg.wrench.force.x))
    return out


def tracking_errors(series: dict[str, list]) -> list[tuple[float, float]]:
    """(t [s] from the first state, x1d - x1 [m]) with x1d from the reference nearest in stamp."""
    refs = sorted(series["ref"], key=lambda r: r[0])
    keys = [r[0] for r in refs]
    st = series["state"]
    if not st or not refs:
        return []
    t0 = st[0][0]
    out = []
    for t_ns, x1, _x2, _f in st:
        i = bisect.bisect_left(keys, t_ns)
        cands = [j for j in (i - 1, i) if 0 <= j < len(refs)]
        j = min(cands, key=lambda j: abs(keys[j] - t_ns))
        if abs(keys[j] - t_ns) > 5_000_000:  # no reference within 5 ms of this sample
            continue
        x1d = shift(refs[j][1], (t_ns - keys[j]) * 1e-9)[0]
        out.append(((t_ns - t0) * 1e-9, x1d - x1))
    return out


def tracking_metrics(bag: str | Path, t_from: float = 2.0, t_to: float | None = None) -> dict[str, Any]:
    s = load_series(bag)
    err = tracking_errors(s)
    t_end = err[-1][0] if err else 0.0
    t_to = t_end if t_to is None else t_to
    t_from = t_from if t_end > t_from + 0.5 else 0.5 * t_end
    sel = [e for t, e in err if t_from <= t <= t_to]
    us = [u for _t, u in s["u"]]
    skip = int(0.5 * len(us) / max(t_end, 1e-9)) if t_end > 0 else 0
    return {
        "window": f"{t_from:.1f}-{t_to:.1f} s",
        "samples": len(sel),
        "rms_err_mm": 1e3 * math.sqrt(sum(e * e for e in sel) / len(sel)) if sel else math.nan,
        "max_err_mm": 1e3 * max(abs(e) for e in sel) if sel else math.nan,
        "max_abs_u_mA": max((abs(u) for u in us[skip:]), default=math.nan),
    }
