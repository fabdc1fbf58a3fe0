"""Tracking metrics computed from a bag's raw messages (the run summary and the report use this)."""
from __future__ import annotations

import ast
import bisect
import math
import tempfile
from pathlib import Path
from typing import Any

import yaml

from eha_control.bag.mcap_io import read_attachments, read_bag_info, read_messages
from eha_control.config import load_params, overlay_params
from eha_control.control.reference import Trajectory
from eha_control.stamps import stamp_ns
from eha_control.topics import TOPIC_APPLIED, TOPIC_DHAT, TOPIC_REF, TOPIC_SIM_DISTURBANCE, TOPIC_STATE, TOPIC_VALVE


def load_series(bag: str | Path) -> dict[str, list]:
    """Time series from the bag (a truncated bag is read up to its last complete chunk).

    state (stamp, x1, x2, F) with state_log (log time of each), ref (stamp, Ref), u and applied
    (log time, mA), dhat and dtrue (stamp, N); malformed counts messages that lack a field.
    """
    out: dict[str, list] = {"state": [], "state_log": [], "ref": [], "traj": [], "u": [], "dhat": [], "applied": [],
                            "dtrue": [], "malformed": []}
    for topic, _type, log_ns, msg in read_messages(bag):
        try:
            if topic == TOPIC_STATE:
                out["state"].append((stamp_ns(msg.header.stamp), msg.position[0], msg.velocity[0], msg.effort[0]))
                out["state_log"].append(log_ns)
            elif topic == TOPIC_REF and len(msg.points) >= 2:
                traj = Trajectory.from_msg(msg)
                out["traj"].append(traj)
                out["ref"].append((traj.t0_ns, traj.sample(traj.t0_ns)))
            elif topic == TOPIC_VALVE:
                out["u"].append((log_ns, msg.data))
            elif topic == TOPIC_APPLIED:
                out["applied"].append((log_ns, msg.data))
            elif topic == TOPIC_DHAT:
                out["dhat"].append((stamp_ns(msg.header.stamp), msg.wrench.force.x))
            elif topic == TOPIC_SIM_DISTURBANCE:
                out["dtrue"].append((stamp_ns(msg.header.stamp), msg.wrench.force.x))
        except (IndexError, ZeroDivisionError, ValueError):
            out["malformed"].append((topic, log_ns))
    return out


def tracking_errors(series: dict[str, list]) -> list[tuple[float, float]]:
    """(t [s] from the first state, x1d - x1 [m]), x1d from the newest trajectory that reaches the sample."""
    trajs = sorted(series["traj"], key=lambda r: r.t0_ns)
    keys = [r.t0_ns for r in trajs]
    st = series["state"]
    if not st or not trajs:
        return []
    t0 = st[0][0]
    out = []
    for t_ns, x1, _x2, _f in st:
        i = bisect.bisect_right(keys, t_ns) - 1
        r = trajs[i].sample(t_ns) if i >= 0 else None
        if r is None:  # no reference reaches this sample
            continue
        out.append(((t_ns - t0) * 1e-9, r[0] - x1))
    return out


def default_window(t_end: float, t_from: float = 2.0, t_to: float | None = None) -> tuple[float, float]:
    """The metrics window: [t_from, t_to or the end]; a run shorter than t_from + 0.5 s uses its second half."""
    t_to = t_end if t_to is None else t_to
    t_from = t_from if t_end > t_from + 0.5 else 0.5 * t_end
    return t_from, t_to


def error_stats(err: list[tuple[float, float]], t_from: float, t_to: float) -> dict[str, float]:
    """RMS and max |x1d - x1| [mm] and the sample count over t_from <= t <= t_to."""
    sel = [e for t, e in err if t_from <= t <= t_to]
    return {"samples": len(sel),
            "rms_err_mm": 1e3 * math.sqrt(sum(e * e for e in sel) / len(sel)) if sel else math.nan,
            "max_err_mm": 1e3 * max(abs(e) for e in sel) if sel else math.nan}


def answered_end(series: dict[str, list]) -> float | None:
    """Time [s, from the first state] of the last state the controller answered: states after it were
    published while the graph stopped (the valve's watchdog then holds 0 mA), not part of the run's
    control. None without currents."""
    st, us = series["state"], series["u"]
    if not st or not us:
        return None
    return (us[-1][0] - st[0][0]) * 1e-9


def tracking_metrics(bag: str | Path, t_from: float = 2.0, t_to: float | None = None) -> dict[str, Any]:
    """The run summary's numbers: error over the window (see default_window; it ends at the last answered
    state, answered_end), max |u| after 0.5 s."""
    s = load_series(bag)
    err = tracking_errors(s)
    t_end = err[-1][0] if err else 0.0
    end = answered_end(s)
    if end is not None:
        t_end = min(t_end, end)
    t_from, t_to = default_window(t_end, t_from, t_to)
    us = [u for _t, u in s["u"]]
    skip = int(0.5 * len(us) / max(t_end, 1e-9)) if t_end > 0 else 0
    return {
        "window": f"{t_from:.1f}-{t_to:.1f} s",
        **error_stats(err, t_from, t_to),
        "max_abs_u_mA": max((abs(u) for u in us[skip:]), default=math.nan),
    }


def bag_params(bag: str | Path, info: dict[str, Any] | None = None) -> tuple[dict[str, dict[str, Any]] | None, str]:
    """The parameters a run used and where they came from, or (None, reason).

    The recorder stores the effective parameters (flattened ``node.param -> repr(value)``) as the
    metadata record "eha_params" and the params file as the attachment "params.yaml"; the file is
    laid over the metadata (over this machine's config/eha.yaml defaults when there is no metadata).
    """
    info = info if info is not None else read_bag_info(bag)
    params: dict[str, dict[str, Any]] | None = None
    used: list[str] = []
    meta = info["metadata"].get("eha_params")
    if meta:
        params = {}
        for key, text in meta.items():
            node, _, name = key.partition(".")
            try:
                value = ast.literal_eval(text)
            except (ValueError, SyntaxError):
                value = text
            params.setdefault(node, {})[name] = value
        used.append('metadata "eha_params"')
    if "params.yaml" in info["attachments"]:
        _media, data = read_attachments(bag).get("params.yaml", ("", b""))
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "params.yaml"
            f.write_bytes(data)
            try:
                if params is None:
                    params = load_params(f)
                    used.append("config/eha.yaml defaults")
                else:
                    overlay_params(params, f)
                used.insert(0, 'attachment "params.yaml"')
            except (yaml.YAMLError, ValueError, AttributeError) as exc:
                used.append(f"(attachment params.yaml unreadable: {exc})")
    if params is None:
        return None, "none recorded in the bag"
    return params, " over ".join(used)


def theta_of_diagnostics(msg: Any) -> dict[int, float]:
    """{state stamp [ns]: theta_hat} of controller_node in one DiagnosticArray (empty for any other)."""
    out = {}
    for st in msg.status:
        if st.name == "eha/controller":
            kv = {v.key: v.value for v in st.values}
            if "theta_hat" in kv and "theta_stamp_ns" in kv:
                out[int(float(kv["theta_stamp_ns"]))] = float(kv["theta_hat"])
    return out


CHAIN_TOPICS = (TOPIC_STATE, TOPIC_DHAT, TOPIC_VALVE)


def chain_rows(bag: str | Path) -> dict[str, list[tuple]]:
    """Per topic of the chain (state, d_hat, current), its numbers in the order the topic's one publisher
    sent them (stamps included for the stamped topics; a current's log time can differ by a period between
    runs, as its arrival at the recorder races the next state's), consecutive repeats (a lockstep retry's
    resent answers) once. Two runs computed the same, bit for bit, when these are equal."""
    rows: dict[str, list[tuple]] = {t: [] for t in CHAIN_TOPICS}
    for topic, _t, _log, msg in read_messages(bag, topics=list(CHAIN_TOPICS)):
        if topic == TOPIC_STATE:
            st = msg.header.stamp
            row: tuple = (st.sec, st.nanosec, msg.position[0], msg.velocity[0], msg.effort[0])
        elif topic == TOPIC_DHAT:
            row = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.wrench.force.x)
        else:
            row = (msg.data,)
        if not rows[topic] or rows[topic][-1] != row:
            rows[topic].append(row)
    return rows
