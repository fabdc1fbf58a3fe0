"""Open-loop re-run of a recorded run (ROS-free): the DOB and the controller over recorded data.

``./eha.sh replay BAG --rerun [--params FILE.yaml] --record OUT.mcap`` feeds every recorded state
sample and its reference through the same core objects the nodes use (``make_estimator``,
``TrackingController``), with the run's parameters (from the bag) overlaid by ``--params``, and
writes what dob_node and controller_node would have published into a bag in the same contract.

The computations mirror the nodes exactly, so an unchanged re-run of a lockstep bag reproduces
the recorded d_hat and current bit for bit:

* dob_node: states in arrival order, a stamp not newer than the last is skipped; x3 = effort / A;
  ``update(x1, x2, x3, dt)`` with dt = 1/rate_hz in lockstep, else the stamp difference when it lies
  in (0, 10/rate_hz);
* controller_node: ``ref = Trajectory.from_msg(msg, 1/rate_hz).sample(state stamp)`` from the reference
  with the state's stamp, ``step(ref, x1, x2, effort / A, d_hat)``.

On a realtime or rig bag the controller ran on its own loop with the latest samples it had; the
re-run evaluates it once per state sample (the reference is the latest one not newer than the state,
extrapolated to the state's stamp, as the realtime loop does), so it is the lockstep equivalent of
that run, not a copy of its timing. Live parameter changes made during the run are not in the bag.
"""
from __future__ import annotations

import argparse
import bisect
import copy
import math
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geometry_msgs.msg import WrenchStamped
from std_msgs.msg import Float64

from eha_control.bag import cdr
from eha_control.bag.mcap_io import BagWriter, read_bag_info, read_messages
from eha_control.bag.metrics import bag_params, theta_of_diagnostics
from eha_control.config import load_params, overlay_params, write_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.observer import make_estimator
from eha_control.control.reference import Trajectory
from eha_control.model.eha import EHAParams
from eha_control.param_specs import EXTRA_DEFAULTS
from eha_control.stamps import finite, set_stamp, stamp_ns
from eha_control.topics import TOPIC_DHAT, TOPIC_REF, TOPIC_SIM_DISTURBANCE, TOPIC_STATE, TOPIC_VALVE

RECORDED_PREFIX = "/eha/recorded"  # the source bag's d_hat and current are kept under this prefix
COPIED = (TOPIC_STATE, TOPIC_REF, "/clock", TOPIC_SIM_DISTURBANCE)  # copied unchanged (raw CDR)
DT_ACCEPT_FACTOR = 10.0  # dob_node: a measured period beyond this many nominal periods is not used


@dataclass
class RerunResult:
    """Recomputed d_hat and u per state sample, and how they compare with the recorded ones."""

    params: dict[str, dict[str, Any]]
    params_source: str
    stamps_ns: list[int] = field(default_factory=list)  # state stamp of each d_hat
    log_ns: list[int] = field(default_factory=list)  # log time of that state
    d_hat: list[float] = field(default_factory=list)
    u_stamps_ns: list[int] = field(default_factory=list)  # state stamp of each u
    u_log_ns: list[int] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    theta_hat: list[float] = field(default_factory=list)  # flow-gain estimate after each step [-]
    saturated: int = 0
    skipped: dict[str, int] = field(default_factory=lambda: {"duplicate": 0, "malformed": 0, "no_reference": 0})
    compare: dict[str, Any] = field(default_factory=dict)


def rerun_params(bag: str | Path, overlay: str | Path | None = None) -> tuple[dict[str, dict[str, Any]], str]:
    """The bag's parameters (config defaults if it has none) with the sections of `overlay` laid over them."""
    params, source = bag_params(bag)
    if params is None:
        params, source = load_params(), "config/eha.yaml defaults (the bag records no parameters)"
    params = copy.deepcopy(params)
    if overlay:
        overlay_params(params, overlay)
        source = f"{overlay} over {source}"
    return params, source


def rerun(bag: str | Path, overlay: str | Path | None = None) -> RerunResult:
    """Re-run the DOB and controller over the bag's states and references (see the module docstring)."""
    params, source = rerun_params(bag, overlay)
    res = RerunResult(params, source)
    dp, cp = params["dob_node"], params["controller_node"]
    dob_model = EHAParams.from_dict({**dp, "disturbance_enabled": False})
    est = make_estimator(dob_model, dp)
    dob_dt = 1.0 / float(dp["rate_hz"])
    dob_lockstep = bool(dp.get("lockstep", EXTRA_DEFAULTS["lockstep"]))
    ctl_dt = 1.0 / float(cp["rate_hz"])
    ctl = TrackingController(*controller_gains(cp, ctl_dt)[:2], ctl_dt)

    states: list[tuple[int, int, float, float, float]] = []  # stamp, log, x1, x2, effort
    refs: dict[int, Trajectory] = {}
    rec_dhat: dict[int, float] = {}
    rec_u: list[tuple[int, float]] = []
    rec_theta: dict[int, float] = {}  # the controller's theta_hat on /diagnostics, by the state stamp it belongs to
    topics = [TOPIC_STATE, TOPIC_REF, TOPIC_DHAT, TOPIC_VALVE, "/diagnostics"]
    for topic, _t, log_ns, msg in read_messages(bag, topics=topics):
        try:
            if topic == TOPIC_STATE:
                states.append((stamp_ns(msg.header.stamp), log_ns, msg.position[0], msg.velocity[0], msg.effort[0]))
            elif topic == TOPIC_REF:
                traj = Trajectory.from_msg(msg, ctl_dt)  # as controller_node parses it
                if finite(*traj.x, *traj.v, *traj.a):
                    refs[traj.t0_ns] = traj
            elif topic == TOPIC_DHAT:
                rec_dhat.setdefault(stamp_ns(msg.header.stamp), msg.wrench.force.x)
            elif topic == TOPIC_VALVE:
                rec_u.append((log_ns, msg.data))
            else:
                rec_theta.update(theta_of_diagnostics(msg))
        except (IndexError, ValueError):
            res.skipped["malformed"] += 1
    ref_keys = sorted(refs)

    last_ns = -1
    for t_ns, log_ns, x1, x2, f in states:
        if t_ns <= last_ns:
            res.skipped["duplicate"] += 1
            continue
        if not finite(x1, x2, f):
            res.skipped["malformed"] += 1
            continue
        dt = dob_dt
        if not dob_lockstep and last_ns >= 0:
            meas = (t_ns - last_ns) * 1e-9
            dt = meas if 0.0 < meas < DT_ACCEPT_FACTOR * dob_dt else dob_dt
        last_ns = t_ns
        d_hat = est.update(x1, x2, f / dob_model.A, dt)
        res.stamps_ns.append(t_ns)
        res.log_ns.append(log_ns)
        res.d_hat.append(d_hat)
        i = bisect.bisect_right(ref_keys, t_ns) - 1  # the newest trajectory starting at or before the state
        ref = refs[ref_keys[i]].sample(t_ns) if i >= 0 else None
        if ref is None:
            res.skipped["no_reference"] += 1
            continue
        u = ctl.step(ref, x1, x2, f / ctl.model.A, d_hat)
        if not finite(u):  # controller_node never sends it
            u = 0.0
        res.u_stamps_ns.append(t_ns)
        res.u_log_ns.append(log_ns)
        res.u.append(u)
        res.theta_hat.append(ctl.theta_hat)
        res.saturated += int(ctl.saturated)
    lockstep = bool(cp.get("lockstep", EXTRA_DEFAULTS["lockstep"]))
    res.compare = _compare(res, rec_dhat, rec_u, len(states), lockstep and res.skipped["duplicate"] == 0)
    res.compare.update(_compare_theta(res, rec_theta))
    return res


def _compare_theta(res: RerunResult, rec_theta: dict[int, float]) -> dict[str, Any]:
    """The recorded theta_hat (1 Hz, exact digits) against the re-run's after the step of the same state."""
    at = dict(zip(res.u_stamps_ns, res.theta_hat))
    dd = [at[t] - v for t, v in rec_theta.items() if t in at]
    return {"theta_recorded": len(rec_theta), "theta_matched": len(dd),
            "theta_max_abs_diff": max((abs(v) for v in dd), default=math.nan),
            "theta_final": res.theta_hat[-1] if res.theta_hat else math.nan}


def _compare(res: RerunResult, rec_dhat: dict[int, float], rec_u: list[tuple[int, float]],
             n_states: int, lockstep: bool) -> dict[str, Any]:
    """Max and RMS difference to the recorded d_hat (matched by stamp) and u: in lockstep the k-th current
    belongs to the k-th state (matched by order, over the common prefix of a truncated bag); otherwise
    each recorded current is compared with the re-run value of the latest state logged before it."""
    out: dict[str, Any] = {"states": n_states, "d_hat_samples": len(res.d_hat), "u_samples": len(res.u)}
    dd = [res.d_hat[i] - rec_dhat[t] for i, t in enumerate(res.stamps_ns) if t in rec_dhat]
    out["d_hat_matched"] = len(dd)
    out["d_hat_max_abs_diff_N"] = max((abs(v) for v in dd), default=math.nan)
    out["d_hat_rms_diff_N"] = math.sqrt(sum(v * v for v in dd) / len(dd)) if dd else math.nan
    if lockstep:
        pairs = [(a, b) for a, (_log, b) in zip(res.u, rec_u)]
        out["u_matching"] = "by order (lockstep: one current per state)"
    else:
        pairs = []
        for log, u_rec in rec_u:
            i = bisect.bisect_right(res.u_log_ns, log) - 1
            if i >= 0:
                pairs.append((res.u[i], u_rec))
        out["u_matching"] = "recorded current vs re-run at the latest state logged before it"
    du = [a - b for a, b in pairs]
    out["u_matched"] = len(du)
    out["u_max_abs_diff_mA"] = max((abs(v) for v in du), default=math.nan)
    out["u_rms_diff_mA"] = math.sqrt(sum(v * v for v in du) / len(du)) if du else math.nan
    return out


def write_rerun_bag(src: str | Path, res: RerunResult, out: str | Path, overlay: str | Path | None = None) -> dict:
    """The re-run as a bag in the contract: recorded state, reference, /clock (and true d) copied, the
    re-run's d_hat and current on their topics, the recorded ones under /eha/recorded/...; parameters
    as metadata "eha_params" and attachment "params.yaml"; returns the topic counts."""
    if Path(src).resolve() == Path(out).resolve():
        raise ValueError("the re-run bag must not overwrite its source")
    info = read_bag_info(src)
    schema_of = {t: v["type"] for t, v in info["topics"].items()}
    rerun_by_stamp = {t: i for i, t in enumerate(res.stamps_ns)}
    u_by_stamp = {t: i for i, t in enumerate(res.u_stamps_ns)}
    written: set[int] = set()
    with BagWriter(out) as bag, tempfile.TemporaryDirectory() as tmp:
        bag.add_metadata("eha_params", {f"{n}.{k}": repr(v) for n, vals in res.params.items() for k, v in vals.items()})
        bag.add_metadata("eha_rerun", {"source": str(src), "overlay": str(overlay or ""),
                                       "params_source": res.params_source,
                                       **{k: v for k, v in res.compare.items()}})
        pf = Path(tmp) / "params.yaml"
        write_params(res.params, pf)
        bag.add_attachment("params.yaml", pf.read_bytes(), "application/yaml")
        bag.add_topic(TOPIC_DHAT, "geometry_msgs/msg/WrenchStamped")
        bag.add_topic(TOPIC_VALVE, "std_msgs/msg/Float64")
        for topic in (TOPIC_DHAT, TOPIC_VALVE):
            if topic in schema_of:
                bag.add_topic(RECORDED_PREFIX + topic[len("/eha"):], schema_of[topic])
        w = WrenchStamped()
        w.header.frame_id = "piston"
        for topic, type_name, log_ns, data in read_messages(src, raw=True):
            if topic in COPIED:
                bag.add_topic(topic, type_name)
                bag.write(topic, data, log_ns)
            elif topic in (TOPIC_DHAT, TOPIC_VALVE):
                bag.write(RECORDED_PREFIX + topic[len("/eha"):], data, log_ns)
                continue
            if topic != TOPIC_STATE:
                continue
            t_ns = cdr.stamp_ns(data)
            i = rerun_by_stamp.get(t_ns)
            if i is None or t_ns in written:
                continue
            written.add(t_ns)
            set_stamp(w.header.stamp, t_ns)
            w.wrench.force.x = res.d_hat[i]
            bag.write(TOPIC_DHAT, w, log_ns)
            j = u_by_stamp.get(t_ns)
            if j is not None:
                bag.write(TOPIC_VALVE, Float64(data=res.u[j]), log_ns)
        return dict(bag.counts)


def changed_params(base: dict[str, dict[str, Any]], new: dict[str, dict[str, Any]]) -> list[str]:
    """`node.param: old -> new` for every value the overlay changed."""
    return [f"{n}.{k}: {base.get(n, {}).get(k)!r} -> {v!r}" for n, vals in new.items() for k, v in vals.items()
            if base.get(n, {}).get(k) != v]


def rerun_cli(args: argparse.Namespace) -> int:
    """./eha.sh replay BAG --rerun [--params FILE] [--record OUT]: re-run, write the bag, print the comparison."""
    src = Path(args.bag)
    out = Path(args.record) if args.record else src.with_name(src.stem + "-rerun.mcap")
    try:
        info = read_bag_info(src)
        res = rerun(src, args.params)
        counts = write_rerun_bag(src, res, out, args.params)
    except (OSError, ValueError, KeyError) as exc:
        print(f"eha.sh replay --rerun: {exc}", file=sys.stderr)
        return 2
    c = res.compare
    if info["truncated"]:
        print(f"note: {src} is truncated; re-ran the {c['states']} states up to its last complete chunk")
    if c["states"] == 0:
        print(f"eha.sh replay --rerun: {src} has no /eha/state messages: nothing to re-run", file=sys.stderr)
        return 2
    print(f"re-run of {src}: {c['states']} states, params {res.params_source}")
    if args.params:
        base, _ = rerun_params(src)
        diff = changed_params(base, res.params)
        print("changed: " + ("; ".join(diff) if diff else "nothing (the overlay repeats the bag's values)"))
    skipped = {k: v for k, v in res.skipped.items() if v}
    if skipped:
        print("skipped: " + ", ".join(f"{v} {k}" for k, v in skipped.items()))
    print(f"d_hat vs recorded ({c['d_hat_matched']} matched): max |diff| {c['d_hat_max_abs_diff_N']:.6g} N, "
          f"RMS {c['d_hat_rms_diff_N']:.6g} N")
    print(f"u vs recorded ({c['u_matched']} matched, {c['u_matching']}): max |diff| {c['u_max_abs_diff_mA']:.6g} mA, "
          f"RMS {c['u_rms_diff_mA']:.6g} mA; {res.saturated} samples at u_max")
    print(f"theta_hat vs recorded ({c['theta_matched']} of {c['theta_recorded']} diagnostics matched): "
          f"max |diff| {c['theta_max_abs_diff']:.6g}; re-run ends at {c['theta_final']:.6g}")
    print(f"wrote {out}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0
