"""./eha.sh report BAG: the figures and numbers an engineer looks at after a run.

Reads any bag in the contract of DESIGN.md (simulation or rig; a truncated bag up to its last
complete chunk) and writes, into ``--out`` (default ``<bag>-report/``):

* ``paper.png``: the paper's Figs. 5-8 layout (position and reference, tracking error, force A x3,
  d_hat with the true d when the bag has /eha/sim/disturbance, valve current);
* ``timing.png``: state sample-period histogram and trace, state-to-valve latency where derivable;
* ``experiment.png`` with ``--vs BAG2``: both runs overlaid in the paper's Figs. 10-11 layout (position,
  error, force, d_hat, current), e.g. Case 4 against PI + FF on a rig;
* ``metrics.json`` and ``metrics.md``: RMS and max error over the window, max |u|, saturation time,
  rate and period percentiles, dropped samples, the parameters the run used.

A missing topic is named (figures and numbers that need it are left out, the rest are made).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eha_control.bag.mcap_io import read_bag_info, read_messages
from eha_control.bag.metrics import (
    answered_end,
    bag_params,
    default_window,
    error_stats,
    load_series,
    theta_of_diagnostics,
    tracking_errors,
)
from eha_control.bag.peaks import error_peaks, timing_share
from eha_control.control.paper_cases import CASE_TITLES
from eha_control.tools.errors import OneLineParser
from eha_control.topics import TOPIC_APPLIED, TOPIC_DHAT, TOPIC_REF, TOPIC_SIM_DISTURBANCE, TOPIC_STATE, TOPIC_VALVE

# Contract topics the report uses, and what is lost without each.
NEEDED = {
    TOPIC_STATE: "position, error, force and timing panels; error, rate and period metrics",
    TOPIC_REF: "reference and error panels; error metrics",
    TOPIC_DHAT: "d_hat panel",
    TOPIC_VALVE: "control-input panel; max |u|, saturation time and latency",
    TOPIC_APPLIED: "applied-current saturation time",
}
PERCENTILES = (50.0, 90.0, 99.0, 99.9)
SAT_TOL_MA = 1e-9  # |u| within this of u_max counts as saturated [mA]
LATE_FACTOR = 1.5  # a sample period longer than this many nominal periods is late (as LoopStats counts overruns)


@dataclass
class RunData:
    """Everything the report needs from one bag."""

    path: Path
    info: dict[str, Any]
    series: dict[str, list]
    params: dict[str, dict[str, Any]] | None
    params_source: str
    counts: dict[str, int]
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    @property
    def lockstep(self) -> bool:
        """Log times are simulation time: the bag has /clock (plant in lockstep, or an offline case)."""
        return self.counts.get("/clock", 0) > 0

    def param(self, node: str, name: str, default: Any = None) -> Any:
        return (self.params or {}).get(node, {}).get(name, default)


def load_run(path: str | Path) -> RunData:
    """Read a bag (complete or truncated) into a RunData; raises OSError/ValueError if it is no MCAP file."""
    p = Path(path)
    info = read_bag_info(p)
    series = load_series(p)
    counts = {t: int(v["count"]) for t, v in info["topics"].items()}
    diags: dict[str, dict[str, str]] = {}
    series["theta"] = []  # (state stamp [ns], theta_hat) from controller_node's diagnostics
    if counts.get("/diagnostics", 0):
        for _topic, _type, _log, msg in read_messages(p, topics=["/diagnostics"]):
            series["theta"].extend(theta_of_diagnostics(msg).items())
            for st in msg.status:
                diags[st.name] = {"level": str(int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                                               else st.level), "message": st.message,
                                  **{kv.key: kv.value for kv in st.values}}
    counts.update({TOPIC_STATE: len(series["state"]), TOPIC_REF: len(series["ref"]),
                   TOPIC_DHAT: len(series["dhat"]), TOPIC_VALVE: len(series["u"]),
                   TOPIC_APPLIED: len(series["applied"]), TOPIC_SIM_DISTURBANCE: len(series["dtrue"])})
    params, source = bag_params(p, info)
    run = RunData(p, info, series, params, source, counts, diags)
    if info["truncated"]:
        run.notes.append(f"truncated bag (no footer: the recorder did not close it); read up to the last complete "
                         f"chunk: {info['message_count']} messages in {info['chunk_count']} chunks"
                         + (f" (stopped at: {info['error']})" if info.get("error") else ""))
    for topic, lost in NEEDED.items():
        if counts.get(topic, 0) == 0:
            why = "not in the bag" if topic not in info["topics"] else "no messages"
            run.missing.append(topic)
            run.notes.append(f"missing {topic} ({why}): no {lost}")
    if series["malformed"]:
        run.notes.append(f"{len(series['malformed'])} malformed messages skipped (empty arrays)")
    if params is None:
        run.notes.append("no parameters recorded in the bag: u_max, current limit and rate are not known")
    return run


def _pct(values: np.ndarray) -> dict[str, float]:
    if not len(values):
        return {}
    out = {"min": float(np.min(values)), "mean": float(np.mean(values)), "std": float(np.std(values))}
    out.update({f"p{q:g}": float(np.percentile(values, q)) for q in PERCENTILES})
    out["max"] = float(np.max(values))
    return out


def case_of(run: RunData) -> str | None:
    """The paper case the parameters describe (1, 2, 3, 4 or pi), or None."""
    law = run.param("controller_node", "law")
    est = run.param("dob_node", "estimator")
    dist = bool(run.param("plant_node", "disturbance_enabled", True))
    if law == "pi":
        return "pi"
    if law == "nocomp":
        return "2" if dist else "1"
    if law == "comp":
        return {"friedland": "3", "dob": "4"}.get(str(est))
    return None


def _arrays(run: RunData) -> dict[str, np.ndarray]:
    """Series as numpy arrays; times in seconds from the first state stamp (or the first log time)."""
    s = run.series
    st = np.array(s["state"], dtype=float).reshape(-1, 4)
    st_ns = np.array([r[0] for r in s["state"]], dtype=np.int64)
    logs = [v[0] for k in ("u", "applied") for v in s[k]] + list(s["state_log"])
    t0 = int(st_ns[0]) if len(st_ns) else (min(logs) if logs else 0)

    def rel(ns: list[int] | np.ndarray) -> np.ndarray:
        return (np.asarray(ns, dtype=np.int64) - t0) * 1e-9

    return {
        "t0_ns": np.array(t0), "st_ns": st_ns, "st_t": rel(st_ns), "st_log_ns": np.array(s["state_log"], np.int64),
        "x1": st[:, 1], "x2": st[:, 2], "force": st[:, 3],
        "ref_t": rel([r[0] for r in s["ref"]]), "x1d": np.array([r[1][0] for r in s["ref"]], dtype=float),
        "u_log_ns": np.array([v[0] for v in s["u"]], np.int64), "u_t": rel([v[0] for v in s["u"]]),
        "u": np.array([v[1] for v in s["u"]], dtype=float),
        "ua_t": rel([v[0] for v in s["applied"]]), "ua": np.array([v[1] for v in s["applied"]], dtype=float),
        "dh_ns": np.array([v[0] for v in s["dhat"]], np.int64), "dh_t": rel([v[0] for v in s["dhat"]]),
        "dh": np.array([v[1] for v in s["dhat"]], dtype=float),
        "dt_ns": np.array([v[0] for v in s["dtrue"]], np.int64), "dt_t": rel([v[0] for v in s["dtrue"]]),
        "d": np.array([v[1] for v in s["dtrue"]], dtype=float),
        "th_t": rel([v[0] for v in s.get("theta", [])]), "th": np.array([v[1] for v in s.get("theta", [])], float),
    }


def _in(t: np.ndarray, w: tuple[float, float]) -> np.ndarray:
    return (t >= w[0]) & (t <= w[1])


def compute_metrics(run: RunData, window: tuple[float, float] | None = None) -> tuple[dict[str, Any], dict]:
    """The metrics dict (JSON-ready apart from NaN) and the arrays the figures use."""
    a = _arrays(run)
    err = tracking_errors(run.series)
    ends = [float(np.max(a[k])) for k in ("st_t", "u_t", "dh_t", "ref_t") if len(a[k])]
    t_end = err[-1][0] if err else max(ends, default=0.0)
    answered = answered_end(run.series)  # states after the last answered one: published while the graph stopped
    if answered is not None:
        t_end = min(t_end, answered)
    w = default_window(t_end) if window is None else (float(window[0]), float(window[1]))
    rate = run.param("controller_node", "rate_hz") or run.param("plant_node", "rate_hz")
    periods = np.diff(a["st_ns"]) * 1e-6  # [ms], file order
    nominal_ms = 1e3 / float(rate) if rate else (float(np.median(periods)) if len(periods) else math.nan)

    m: dict[str, Any] = {
        "bag": str(run.path), "truncated": bool(run.info["truncated"]), "read_error": run.info.get("error"),
        "messages_read": int(sum(v["count"] for v in run.info["topics"].values())),
        "topics": {t: run.info["topics"][t]["count"] for t in sorted(run.info["topics"])},
        "missing_topics": run.missing, "notes": run.notes, "case": case_of(run),
        "log_time_base": "simulation time (lockstep)" if run.lockstep else "recorder clock",
        "window_s": list(w),
    }
    m["tracking"] = error_stats(err, *w)

    u, ut = a["u"], a["u_t"]
    u_max = run.param("controller_node", "u_max")
    ilim = run.param("plant_node", "current_limit")
    sat = np.abs(u) >= float(u_max) - SAT_TOL_MA if u_max is not None else np.zeros(len(u), bool)
    sat_a = np.abs(a["ua"]) >= float(ilim) - SAT_TOL_MA if ilim is not None else np.zeros(len(a["ua"]), bool)
    per_s = nominal_ms * 1e-3
    m["control"] = {
        "samples": len(u),
        "max_abs_u_mA": float(np.max(np.abs(u[_in(ut, w)]))) if _in(ut, w).any() else math.nan,
        "max_abs_u_all_mA": float(np.max(np.abs(u))) if len(u) else math.nan,
        "rms_u_mA": float(np.sqrt(np.mean(u[_in(ut, w)] ** 2))) if _in(ut, w).any() else math.nan,
        "u_max_mA": float(u_max) if u_max is not None else math.nan,
        "saturated_samples": int(sat.sum()), "saturated_s": float(sat.sum() * per_s) if len(u) else math.nan,
        "saturated_window_s": float((sat & _in(ut, w)).sum() * per_s) if len(u) else math.nan,
        "current_limit_mA": float(ilim) if ilim is not None else math.nan,
        "applied_at_limit_s": float(sat_a.sum() * per_s) if len(a["ua"]) else math.nan,
    }
    dist: dict[str, Any] = {"true_d_known": bool(len(a["d"])), "d_hat_samples": len(a["dh"])}
    sel = _in(a["dh_t"], w)
    if sel.any():
        dist["d_hat_rms_N"] = float(np.sqrt(np.mean(a["dh"][sel] ** 2)))
        dist["d_hat_max_abs_N"] = float(np.max(np.abs(a["dh"][sel])))
    d_err = _d_error(a)
    if d_err is not None:
        t, e, d = d_err
        sel = _in(t, w)
        if sel.any():
            dist["d_err_rms_N"] = float(np.sqrt(np.mean(e[sel] ** 2)))
            dist["d_err_max_N"] = float(np.max(np.abs(e[sel])))
            d_rms = float(np.sqrt(np.mean(d[sel] ** 2)))
            dist["d_err_rel"] = dist["d_err_rms_N"] / d_rms if d_rms > 0 else math.nan
    m["disturbance"] = dist
    th = a["th"]
    m["adaptation"] = {"samples": len(th), "enabled": bool(run.param("controller_node", "adapt", False)),
                       "theta_first": float(th[0]) if len(th) else math.nan,
                       "theta_last": float(th[-1]) if len(th) else math.nan,
                       "theta_min": float(np.min(th)) if len(th) else math.nan,
                       "theta_max": float(np.max(th)) if len(th) else math.nan}
    m["timing"], latency = _timing(run, a, periods, nominal_ms)
    m["peaks"] = _peaks(run, a, err, w, nominal_ms)
    m["diagnostics"] = run.diagnostics
    m["params_source"] = run.params_source
    m["params"] = run.params or {}
    return m, {"a": a, "err": err, "periods": periods, "nominal_ms": nominal_ms, "latency": latency, "window": w}


def _peaks(run: RunData, a: dict[str, np.ndarray], err: list[tuple[float, float]], w: tuple[float, float],
           nominal_ms: float) -> list[dict[str, Any]]:
    """The largest error peaks and the timing events beside each (bag/peaks.py); lockstep has no timing."""
    if not err:
        return []
    e = np.array(err)
    if not run.lockstep and len(a["st_log_ns"]) == len(a["st_ns"]):
        lag = (a["st_log_ns"] - a["st_ns"]) * 1e-6
        rx_t = (a["st_log_ns"] - a["t0_ns"]) * 1e-9  # the recorder's receipts: gaps and bunches show here, not in
        # the stamps (sample instants, canbus/sample_clock.py)
    else:
        lag, rx_t = np.full(len(a["st_ns"]), np.nan), a["st_t"]
    return error_peaks(e[:, 0], e[:, 1], rx_t, lag, a["ua_t"], a["ua"], w, nominal_ms)


def _d_error(a: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(t, d - d_hat, d) at the stamps both topics have, or None."""
    if not len(a["d"]) or not len(a["dh"]):
        return None
    common, i, j = np.intersect1d(a["dt_ns"], a["dh_ns"], return_indices=True)
    if not len(common):
        return None
    return a["dt_t"][i], a["d"][i] - a["dh"][j], a["d"][i]


def _timing(run: RunData, a: dict[str, np.ndarray], periods: np.ndarray,
            nominal_ms: float) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    st_ns = a["st_ns"]
    out: dict[str, Any] = {"state_samples": len(st_ns), "nominal_period_ms": nominal_ms}
    latency: dict[str, np.ndarray] = {}
    if len(st_ns) < 2:
        out["note"] = "fewer than two state samples: no timing"
        return out, latency
    span = (int(st_ns.max()) - int(st_ns.min())) * 1e-9
    uniq = np.unique(st_ns)
    gaps = np.diff(uniq) * 1e-6
    out["duration_s"] = span
    out["rate_hz"] = (len(uniq) - 1) / span if span > 0 else math.nan
    out["period_ms"] = _pct(periods)
    out["log_period_ms"] = _pct(np.diff(a["st_log_ns"]) * 1e-6)
    # missing sample slots: samples the nominal rate would have produced over the span, minus those received
    out["dropped_samples"] = max(0, round(span * 1e3 / nominal_ms) + 1 - len(uniq)) if nominal_ms > 0 else 0
    out["late_periods"] = int(np.sum(gaps > LATE_FACTOR * nominal_ms))
    out["duplicate_stamps"] = int(len(st_ns) - len(uniq))
    out["out_of_order"] = int(np.sum(periods < 0))
    out["states_without_d_hat"] = len(np.setdiff1d(uniq, a["dh_ns"])) if len(a["dh_ns"]) else len(uniq)
    out["valve_minus_state_count"] = int(len(a["u"]) - len(st_ns))
    if run.lockstep:
        out["latency_note"] = ("lockstep: log times are simulation time and the plant waits for every command, so "
                               "the state-to-valve latency is 0 by construction; wall-clock loop timing is in "
                               "/diagnostics")
    elif len(a["u_log_ns"]) and len(a["st_log_ns"]):
        order = np.argsort(a["st_log_ns"], kind="stable")
        slog, sst = a["st_log_ns"][order], st_ns[order]
        ulog = np.sort(a["u_log_ns"])
        # per state: the first valve current received after it and before the next state
        j = np.searchsorted(ulog, slog, side="left")
        nxt = np.append(slog[1:], np.iinfo(np.int64).max)
        ok = (j < len(ulog)) & (ulog[np.minimum(j, len(ulog) - 1)] < nxt)
        latency["state receipt to next valve receipt"] = (ulog[j[ok]] - slog[ok]) * 1e-6
        # per valve current while states arrive: the age of the newest state it can have used
        k = np.searchsorted(slog, ulog, side="right") - 1
        used = (k >= 0) & (ulog <= slog[-1] + int(LATE_FACTOR * nominal_ms * 1e6))
        out["valves_outside_state_span"] = int(np.sum(~used))
        latency["sample age at valve receipt"] = (ulog[used] - sst[k[used]]) * 1e-6
        out["latency_ms"] = {lab: _pct(v) for lab, v in latency.items()}
        out["states_without_valve"] = int(np.sum(~ok))
        out["latency_note"] = ("recorder receive times (transport and recorder delays included); the age counts "
                               "from the state's sample stamp")
    else:
        out["latency_note"] = "no valve current or no state log times: latency not derivable"
    return out, latency


def _lines(fig: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The signals of the paper's figures, (t [s] from the first state, y) each, from `compute_metrics`'s arrays."""
    a, err = fig["a"], fig["err"]
    lines: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if len(a["ref_t"]):
        lines["x1d"] = (a["ref_t"], a["x1d"])
    if len(a["st_t"]):
        lines["x1"] = (a["st_t"], a["x1"])
        lines["force"] = (a["st_t"], a["force"])
    if err:
        e = np.array(err, dtype=float)
        lines["err"] = (e[:, 0], e[:, 1])
    if len(a["dh"]):
        lines["d_hat"] = (a["dh_t"], a["dh"])
    if len(a["d"]):
        lines["d"] = (a["dt_t"], a["d"])
    if len(a["u"]):
        lines["u"] = (a["u_t"], a["u"])
    return lines


def run_label(run: RunData, m: dict[str, Any]) -> str:
    """A run's name in a figure: its case (Case 4, PI + velocity feed-forward baseline, ...) and its file."""
    case = m["case"]
    name = _SHORT_NAMES.get(case or "", CASE_TITLES[case].split(":")[0] if case in CASE_TITLES else "run")
    return f"{name} ({run.path.name})"


_SHORT_NAMES = {"pi": "PI + FF"}  # a case's name in a figure's legend where its title is long


def write_experiment(runs: list[tuple[RunData, dict[str, Any], dict]], path: Path) -> Path:
    """experiment.png: the runs overlaid in the paper's Figs. 10-11 layout (position, error, force, d_hat,
    current); the metrics window of the first run."""
    from eha_control.tools.plots import plot_experiment  # matplotlib: only when drawing

    labels = [run_label(r, m) for r, m, _ in runs]
    title = "Experiment layout (paper Figs. 10-11): " + " vs ".join(lab.split(" (")[0] for lab in labels)
    plot_experiment({lab: _lines(f) for lab, (_, _, f) in zip(labels, runs, strict=True)}, path, title,
                    window=runs[0][2]["window"])
    return path


def write_figures(run: RunData, m: dict[str, Any], fig: dict, out: Path) -> list[Path]:
    """paper.png and timing.png; returns the files written."""
    a, w = fig["a"], fig["window"]
    case = m["case"]
    title = f"{CASE_TITLES.get(case, 'Run') if case else 'Run'}\n{run.path.name}" + (" (truncated)"
                                                                                    if m["truncated"] else "")
    lines = _lines(fig)
    from eha_control.tools.plots import plot_adaptation, plot_run, plot_timing  # matplotlib: only when drawing

    need = {"pos": [TOPIC_STATE, TOPIC_REF], "err": [TOPIC_STATE, TOPIC_REF],
            "force": [TOPIC_STATE], "dist": [TOPIC_DHAT], "u": [TOPIC_VALVE]}
    notes = {k: "missing " + ", ".join(t for t in v if t in run.missing) for k, v in need.items()}
    fed_back = run.param("controller_node", "law", "comp") == "comp"
    show_d = "d_hat" in lines or "d" in lines or m["case"] in ("3", "4")
    paper = out / "paper.png"
    plot_run(lines, paper, title, show_d=show_d, d_hat_fed_back=fed_back, window=w, notes=notes)
    timing = out / "timing.png"
    per = {}
    if len(fig["periods"]):
        per["state stamps"] = (a["st_t"][1:], fig["periods"])
        if not run.lockstep and len(a["st_log_ns"]) > 1:
            per["state receipt (recorder)"] = (a["st_t"][1:], np.diff(a["st_log_ns"]) * 1e-6)
    plot_timing(timing, f"Loop timing\n{run.path.name}", per, fig["nominal_ms"], fig["latency"],
                m["timing"].get("latency_note", ""))
    files = [paper, timing]
    if len(a["th"]):
        files.append(out / "adaptation.png")
        plot_adaptation(files[-1], f"Flow-gain estimate\n{run.path.name}", a["th_t"], a["th"],
                        (run.param("controller_node", "theta_min"), run.param("controller_node", "theta_max")))
    return files


def _clean(x: Any) -> Any:
    """NaN/inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _f(v: Any, fmt: str = ".5g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def headline(m: dict[str, Any]) -> list[str]:
    """The lines printed to the terminal and put at the top of metrics.md."""
    tr, c, tm, d = m["tracking"], m["control"], m["timing"], m["disturbance"]
    w = m["window_s"]
    out = [f"report: {m['bag']} ({m['messages_read']} messages; log times: {m['log_time_base']})"]
    out += [("WARNING: " if "truncated" in n or "missing" in n else "note: ") + n for n in m["notes"]]
    out.append(f"tracking error over {w[0]:.2f}-{w[1]:.2f} s: RMS {_f(tr['rms_err_mm'])} mm, max "
               f"{_f(tr['max_err_mm'])} mm ({tr['samples']} samples)")
    out.append(f"control: max |u| {_f(c['max_abs_u_mA'], '.4g')} mA in the window ({_f(c['max_abs_u_all_mA'], '.4g')}"
               f" mA overall); saturated at u_max {_f(c['u_max_mA'], 'g')} mA for {_f(c['saturated_s'], '.4g')} s")
    if "d_err_rms_N" in d:
        out.append(f"disturbance: d - d_hat RMS {_f(d['d_err_rms_N'], '.4g')} N, max {_f(d['d_err_max_N'], '.4g')} N "
                   f"({100 * d['d_err_rel']:.1f} % of d RMS)")
    elif "d_hat_rms_N" in d:
        out.append(f"disturbance: d_hat RMS {_f(d['d_hat_rms_N'], '.4g')} N (true d not in the bag)")
    if "period_ms" in tm:
        p = tm["period_ms"]
        out.append(f"loop: {_f(tm['rate_hz'], '.1f')} Hz from state stamps; period p50 {_f(p['p50'], '.3f')} / p99 "
                   f"{_f(p['p99'], '.3f')} / max {_f(p['max'], '.3f')} ms; {tm['dropped_samples']} dropped "
                   f"(vs the nominal rate), {tm['late_periods']} late periods, "
                   f"{tm['duplicate_stamps']} duplicate, {tm['states_without_d_hat']} states without d_hat")
        if "latency_ms" in tm:
            for lab, q in tm["latency_ms"].items():
                if q:
                    out.append(f"latency ({lab}): p50 {_f(q['p50'], '.3f')} / p99 {_f(q['p99'], '.3f')} / max "
                               f"{_f(q['max'], '.3f')} ms")
        else:
            out.append(f"latency: {tm.get('latency_note', 'n/a')}")
    if m.get("peaks"):
        out.append(f"error peaks: {timing_share(m['peaks'])} coincide with timing events")
        out += [f"  t {p['t_s']:.3f} s: {p['err_mm']:+.5f} mm, {p['cause']}" for p in m["peaks"]]
    comp = [f"{name.split('/')[-1]} p50 {v['compute_p50_us']} / p99 {v['compute_p99_us']} us"
            for name, v in sorted(m["diagnostics"].items()) if "compute_p50_us" in v]
    if comp:
        out.append("compute time per sample (last /diagnostics): " + "; ".join(comp))
    out.append(f"params: {m['params_source']}")
    return out


def markdown(m: dict[str, Any]) -> str:
    """metrics.md: headline, a metrics table and the parameters."""
    rows = [("RMS error [mm]", m["tracking"]["rms_err_mm"]), ("max error [mm]", m["tracking"]["max_err_mm"]),
            ("error samples", m["tracking"]["samples"]), ("max abs u, window [mA]", m["control"]["max_abs_u_mA"]),
            ("max abs u, all [mA]", m["control"]["max_abs_u_all_mA"]),
            ("saturated at u_max [s]", m["control"]["saturated_s"]),
            ("applied at current limit [s]", m["control"]["applied_at_limit_s"])]
    for k, lab in (("d_err_rms_N", "d - d_hat RMS [N]"), ("d_err_max_N", "d - d_hat max [N]"),
                   ("d_hat_rms_N", "d_hat RMS [N]")):
        if k in m["disturbance"]:
            rows.append((lab, m["disturbance"][k]))
    ad = m.get("adaptation", {})
    if ad.get("samples"):
        rows += [("theta_hat first / last", f"{ad['theta_first']:.5g} / {ad['theta_last']:.5g}"),
                 ("theta_hat min / max", f"{ad['theta_min']:.5g} / {ad['theta_max']:.5g}")]
    tm = m["timing"]
    if "period_ms" in tm:
        rows += [("rate [Hz]", tm["rate_hz"])] + [(f"period {q} [ms]", v) for q, v in tm["period_ms"].items()]
        rows += [("dropped samples (vs nominal rate)", tm["dropped_samples"]), ("late periods", tm["late_periods"]),
                 ("duplicate stamps", tm["duplicate_stamps"]),
                 ("states without d_hat", tm["states_without_d_hat"])]
        for lab, q in tm.get("latency_ms", {}).items():
            rows += [(f"latency {lab} {k} [ms]", v) for k, v in q.items() if k in ("p50", "p99", "max")]
    w = m["window_s"]
    lines = ["# Run report", "", "```", *headline(m), "```", "",
             f"Window {w[0]:g}-{w[1]:g} s (from the first state stamp).", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_f(v) if isinstance(v, float) else v} |" for k, v in rows]
    lines += ["", f"## Parameters ({m['params_source']})", "", "| parameter | value |", "|---|---|"]
    lines += [f"| {node}.{k} | {v} |" for node, vals in sorted(m["params"].items()) for k, v in vals.items()]
    return "\n".join(lines) + "\n"


def make_report(bag: str | Path, out: str | Path | None = None,
                window: tuple[float, float] | None = None,
                vs: str | Path | None = None) -> tuple[dict[str, Any], list[Path]]:
    """Write figures, metrics.json and metrics.md for `bag` into `out`; return the metrics and the files.
    `vs`: a second bag (e.g. PI + FF beside Case 4), drawn with this one in experiment.png."""
    run = load_run(bag)
    m, fig = compute_metrics(run, window)
    other = None
    if vs is not None:
        run_vs = load_run(vs)
        other = (run_vs, *compute_metrics(run_vs, tuple(fig["window"])))
    out_dir = Path(out) if out else run.path.with_name(run.path.stem + "-report")
    out_dir.mkdir(parents=True, exist_ok=True)
    files = write_figures(run, m, fig, out_dir)
    if other is not None:
        files.append(write_experiment([(run, m, fig), other], out_dir / "experiment.png"))
    (out_dir / "metrics.json").write_text(json.dumps(_clean(m), indent=1))
    (out_dir / "metrics.md").write_text(markdown(m))
    return m, [*files, out_dir / "metrics.json", out_dir / "metrics.md"]


def run_cli(args: argparse.Namespace) -> int:
    """Make the report, print the headline; a bad or missing file is a clear error, not a traceback."""
    try:
        m, files = make_report(args.bag, args.out, tuple(args.window) if args.window else None, args.vs)
    except (OSError, ValueError) as exc:
        bags = args.bag + (f" or {args.vs}" if args.vs else "")
        print(f"eha.sh report: cannot read {bags}: {exc}", file=sys.stderr)
        return 2
    print("\n".join(headline(m)))
    print(f"wrote {files[0].parent}/: " + ", ".join(f.name for f in files))
    return 0


def add_arguments(rp: argparse.ArgumentParser) -> None:
    """The options of ./eha.sh report and of the `report` executable."""
    rp.add_argument("bag", help="MCAP bag in the eha_control contract (a truncated one is read to its last chunk)")
    rp.add_argument("--out", default=None, help="output directory (default: <bag>-report next to the bag)")
    rp.add_argument("--window", nargs=2, type=float, metavar=("T0", "T1"), default=None,
                    help="metrics window [s] from the first state sample (default: 2 s to the end)")
    rp.add_argument("--vs", default=None, metavar="BAG",
                    help="a second bag (e.g. PI + FF beside Case 4) drawn with this one in experiment.png, the "
                         "paper's Figs. 10-11 layout: position, error, force, d_hat, current")


def main(argv: list[str] | None = None) -> int:
    """The `report` executable: the options of ./eha.sh report."""
    ap = OneLineParser(prog="report", description="figures, loop timing and metrics of a recorded bag")
    add_arguments(ap)
    return run_cli(ap.parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    raise SystemExit(main())
