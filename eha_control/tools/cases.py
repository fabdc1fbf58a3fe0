"""./eha.sh cases: the paper's cases offline, written as bags, metrics and figures."""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from eha_control.bag.mcap_io import BagWriter
from eha_control.config import load_params, write_params
from eha_control.control.dob_response import measure_dob_response
from eha_control.control.paper_cases import CASE_TITLES, CASES, case_params, set_rate
from eha_control.model.eha import EHAParams
from eha_control.stamps import set_stamp
from eha_control.tools.plots import plot_case, plot_comparison, plot_dob_tf
from eha_control.topics import TOPIC_APPLIED, TOPIC_DHAT, TOPIC_REF, TOPIC_SIM_DISTURBANCE, TOPIC_STATE, TOPIC_VALVE
from eha_sim.simulate import Trace, metrics, simulate


def write_trace_bag(tr: Trace, path: Path, params: dict, dt: float, ilim: float) -> None:
    """The trace in the topic contract of DESIGN.md (log time = simulation time).

    Besides the contract's topics it carries the true disturbance d on /eha/sim/disturbance, and the
    parameters as the recorder stores them (metadata "eha_params", attachment "params.yaml").
    """
    n = len(tr.t)
    dns = round(dt * 1e9)
    with BagWriter(path) as bag, tempfile.TemporaryDirectory() as tmp:
        bag.add_metadata("eha_params", {f"{k}.{p}": repr(v) for k, vals in params.items() for p, v in vals.items()})
        write_params(params, Path(tmp) / "params.yaml")
        bag.add_attachment("params.yaml", (Path(tmp) / "params.yaml").read_bytes(), "application/yaml", 0, 0)
        for i in range(n):
            t_ns = i * dns
            c = Clock()
            set_stamp(c.clock, t_ns)
            bag.write("/clock", c, t_ns)
            s = JointState(name=["piston"], position=[tr.x1[i]], velocity=[tr.x2[i]], effort=[tr.force[i]])
            set_stamp(s.header.stamp, t_ns)
            bag.write(TOPIC_STATE, s, t_ns)
            j = min(i + 1, n - 1)
            r = JointTrajectory(joint_names=["piston"])
            set_stamp(r.header.stamp, t_ns)
            r.points = [JointTrajectoryPoint(positions=[tr.x1d[i]], velocities=[tr.v1d[i]], accelerations=[tr.a1d[i]]),
                        JointTrajectoryPoint(positions=[tr.x1d[j]], velocities=[tr.v1d[j]], accelerations=[tr.a1d[j]],
                                             time_from_start=Duration(sec=0, nanosec=dns))]
            bag.write(TOPIC_REF, r, t_ns)
            w = WrenchStamped()
            set_stamp(w.header.stamp, t_ns)
            w.header.frame_id = "piston"
            w.wrench.force.x = tr.d_hat[i]
            bag.write(TOPIC_DHAT, w, t_ns)
            w.wrench.force.x = tr.d[i]
            bag.write(TOPIC_SIM_DISTURBANCE, w, t_ns)
            bag.write(TOPIC_VALVE, Float64(data=tr.u[i]), t_ns)
            bag.write(TOPIC_APPLIED, Float64(data=max(-ilim, min(ilim, tr.u[i]))), t_ns)


def _md_table(rows: dict[str, dict[str, float]], rate: float) -> str:
    cols = [("rms_err_mm", "RMS err [mm]"), ("max_err_mm", "max err [mm]"), ("max_abs_u_mA", "max abs u [mA]"),
            ("force_amp_N", "force amp [N]"), ("d_hat_err_rms_N", "d_hat err RMS [N]"),
            ("d_hat_err_rel", "d_hat err rel")]
    out = [f"Metrics over 2-6 s at {rate:g} Hz (max |u| after 0.5 s)\n",
           "| case | " + " | ".join(c[1] for c in cols) + " | case 4 better by |",
           "|---|" + "---|" * (len(cols) + 1)]
    r4 = rows["4"]["rms_err_mm"]
    for c, m in rows.items():
        ratio = m["rms_err_mm"] / r4 if r4 > 0 else math.nan
        out.append(f"| {c} | " + " | ".join(f"{m.get(k, math.nan):.4g}" for k, _ in cols) + f" | {ratio:.2f}x |")
    return "\n".join(out) + "\n"


def run_cases(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = set_rate(load_params(args.params), args.rate)
    dt = 1.0 / args.rate
    rows: dict[str, dict[str, float]] = {}
    traces: dict[str, Trace] = {}
    for c in CASES:
        p = case_params(c, base)
        tr = simulate(p, args.duration)
        traces[c] = tr
        rows[c] = metrics(tr)
        write_trace_bag(tr, out / f"case-{c}.mcap", p, dt, float(p["plant_node"]["current_limit"]))
        plot_case(tr, c, out / f"case-{c}.png", title=f"{CASE_TITLES[c]} ({args.rate:g} Hz)")
        print(f"case {c:>2}: RMS {rows[c]['rms_err_mm']:.5f} mm, max {rows[c]['max_err_mm']:.5f} mm, "
              f"max |u| {rows[c]['max_abs_u_mA']:.3f} mA, d_hat err {100 * rows[c]['d_hat_err_rel']:.1f} %")
    plot_comparison(traces, out / "comparison.png")
    dob = base["dob_node"]
    model = EHAParams.from_dict(base["plant_node"])
    fr = measure_dob_response(model, float(dob["KP"]), float(dob["KI"]), dt)
    plot_dob_tf(fr, float(dob["KP"]), float(dob["KI"]), model.m, out / "fig3-dob-tf.png")
    (out / "metrics.json").write_text(json.dumps({"rate_hz": args.rate, "cases": rows, "dob_response": fr}, indent=1))
    (out / "metrics.md").write_text(_md_table(rows, args.rate))
    print(f"wrote {out}/case-*.mcap, case-*.png, comparison.png, fig3-dob-tf.png, metrics.md, metrics.json")
    return 0
