"""Figures in the layout of the paper: case traces (Figs. 5-8), DOB error Bode plot (Fig. 3), case comparison.

Uses matplotlib's object API (`Figure`, rendered by Agg), never pyplot, so it needs no display and leaves
any interactive backend alone. Errors in this simulation are micrometres: the error axes are scaled to the
signal after the start-up transient (`settle` seconds), but shown in mm like the paper.
"""
from __future__ import annotations

import math
import os
import textwrap
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter

from eha_control.control.observer import error_gain_db, error_phase_deg, error_tf, error_tf_paper
from eha_control.control.paper_cases import CASE_TITLES

if TYPE_CHECKING:  # the offline traces come from the simulator; the plots of a bag need none of it
    from eha_sim.simulate import Trace

DPI = 110
SETTLE_S = 0.5  # start-up transient excluded from the error-axis scaling [s]
_NOT_FED_BACK = ("1", "2", "pi")  # cases whose controller does not use d_hat
_PANEL_TITLES = {
    "pos": "Position tracking performance",
    "err": r"Position tracking error ($x_{1d} - x_1$)",
    "force": r"Force ($Ax_3$)",
    "dist": r"Disturbance $d$ and estimate $\hat d$",
    "u": r"Control input ($u$)",
}


def _mm_formatter() -> ScalarFormatter:
    f = ScalarFormatter(useMathText=True)
    f.set_powerlimits((-2, 3))
    return f


Line = tuple[np.ndarray, np.ndarray]  # (t [s], y) of one plotted signal


def _scale_after(ax: Axes, lines: Sequence[Line], settle: float, unit: str, headroom: float = 0.0) -> None:
    """Symmetric y-limits from the samples at t >= settle, plus `headroom` (fraction of the span) on top for
    a legend or a text box; a right-hand panel note says when the start-up transient is clipped."""
    late = [y[(t >= settle) & np.isfinite(y)] for t, y in lines]
    early = [y[(t < settle) & np.isfinite(y)] for t, y in lines]
    if sum(len(y) for y in late) < 2:
        return
    a = max(float(np.max(np.abs(y))) for y in late if len(y))
    if not (a > 0 and math.isfinite(a)):
        return
    lo, hi = -1.08 * a, (1.08 + 2.0 * headroom) * a
    ax.set_ylim(lo, hi)
    early_max = max((float(np.max(np.abs(y))) for y in early if len(y)), default=0.0)
    if early_max > hi:
        ax.set_title(f"t < {settle:g} s: start-up peak {early_max:.3g} {unit} off scale", loc="right", fontsize=7,
                     color="0.35")


def _rms_max(t: np.ndarray, e: np.ndarray, t0: float, t1: float = math.inf) -> tuple[float, float, float]:
    sel = (t >= t0) & (t <= t1)
    if not sel.any():
        t0 = float(t[0]) if len(t) else 0.0
        sel = t >= t0
    if not sel.any():
        return math.nan, math.nan, t0
    return float(np.sqrt(np.mean(e[sel] ** 2))), float(np.max(np.abs(e[sel]))), t0


def _window_text(t0: float, t1: float) -> str:
    return f"t ≥ {t0:.4g} s" if math.isinf(t1) else f"{t0:.4g}-{t1:.4g} s"


def _note(ax: Axes, text: str, width: int = 80) -> None:
    """A centred red note in an empty panel (wrapped so the layout keeps the panel width)."""
    ax.text(0.5, 0.5, textwrap.fill(text, width), transform=ax.transAxes, ha="center", va="center", fontsize=8,
            color="C3")


def plot_case(tr: Trace, case: str, path: str | os.PathLike, title: str | None = None,
              settle: float = SETTLE_S) -> None:
    """PNG of one run in the paper's Figs. 5-8 layout: x1d/x1, error, force, (d, d_hat), u vs time."""
    t = np.asarray(tr.t, dtype=float)
    x1d, x1 = np.asarray(tr.x1d, dtype=float), np.asarray(tr.x1, dtype=float)
    d = np.asarray(tr.d, dtype=float)
    lines = {"x1d": (t, x1d), "x1": (t, x1), "err": (t, x1d - x1), "force": (t, np.asarray(tr.force, dtype=float)),
             "d": (t, d), "d_hat": (t, np.asarray(tr.d_hat, dtype=float)), "u": (t, np.asarray(tr.u, dtype=float))}
    show_d = case in ("3", "4") or bool(np.any(d != 0.0))
    head = title if title is not None else CASE_TITLES.get(case, f"Case {case}")
    plot_run(lines, path, head, show_d=show_d, d_hat_fed_back=case not in _NOT_FED_BACK, settle=settle)


def _rms_max_box(ax: Axes, t: np.ndarray, e: np.ndarray, window: tuple[float, float], unit: str, what: str = "",
                 left: bool = False) -> None:
    """The RMS and max of `e` over `window` in a text box at the panel's top right (top left if `left`)."""
    rms, emax, t0 = _rms_max(t, e, *window)
    ax.text(0.005 if left else 0.995, 0.96,
            f"{_window_text(t0, window[1])}: {what}RMS {rms:.3g} {unit}, max {emax:.3g} {unit}",
            transform=ax.transAxes, ha="left" if left else "right", va="top", fontsize=8,
            bbox={"fc": "white", "ec": "0.8", "alpha": 0.85})


def _position_panel(a: Axes, has: dict[str, Line]) -> None:
    """x1d and x1 [mm], with room above for the legend."""
    pos = [(k, lab, c, lw, ls) for k, lab, c, lw, ls in (("x1d", r"$x_{1d}$", "C0", 1.6, "-"),
                                                           ("x1", r"$x_1$", "C3", 1.0, "--")) if k in has]
    for k, lab, c, lw, ls in pos:
        a.plot(has[k][0], 1e3 * has[k][1], color=c, lw=lw, ls=ls, label=lab)
    a.set_ylabel("Position [mm]")
    amp = max((float(np.nanmax(np.abs(has[k][1]))) for k, *_ in pos), default=0.0) * 1e3
    if amp > 0 and math.isfinite(amp):
        a.set_ylim(-1.15 * amp, 1.7 * amp)
    if pos:
        a.legend(loc="upper right", fontsize=8, ncol=2)


def _error_panel(a: Axes, has: dict[str, Line], window: tuple[float, float], settle: float) -> None:
    """x1d - x1 [mm] with its RMS and max over `window`."""
    if "err" in has:
        t, err = has["err"][0], 1e3 * has["err"][1]
        a.plot(t, err, color="C0", lw=0.9)
        a.axhline(0.0, color="0.6", lw=0.5)
        a.yaxis.set_major_formatter(_mm_formatter())
        _scale_after(a, [(t, err)], settle, "mm", headroom=0.3)
        _rms_max_box(a, t, err, window, "mm")
    a.set_ylabel("Position error [mm]")


def _signal_panel(a: Axes, has: dict[str, Line], key: str, color: str, unit: str, label: str, settle: float) -> None:
    """One signal (force [N], current [mA]) scaled to its samples after the start-up transient."""
    if key in has:
        a.plot(*has[key], color=color, lw=0.9)
        _scale_after(a, [has[key]], settle, unit)
    a.set_ylabel(label)


def _disturbance_panel(a: Axes, has: dict[str, Line], d_hat_fed_back: bool, window: tuple[float, float],
                       settle: float) -> None:
    """d and d_hat [N]; the RMS and max of d - d_hat over `window` when both share a time base."""
    if "d" in has:
        a.plot(*has["d"], color="C0", lw=1.4, label=r"$d$")
    if "d_hat" in has:
        est = r"Estimated $d$ ($\hat d$)" + ("" if d_hat_fed_back else ", not fed back")
        a.plot(*has["d_hat"], color="C1", lw=0.9, ls="--", label=est)
    dl = [has[k] for k in ("d", "d_hat") if k in has]
    if dl:
        a.legend(loc="upper right", fontsize=8, ncol=2)
        _scale_after(a, dl, settle, "N", headroom=0.35)
    if "d" in has and "d_hat" in has and np.array_equal(has["d"][0], has["d_hat"][0]):
        _rms_max_box(a, has["d"][0], has["d"][1] - has["d_hat"][1], window, "N", r"$d-\hat d$ ", left=True)
    a.set_ylabel("Disturbance [N]")


_PANEL_SIGNALS = {"pos": ("x1d", "x1"), "err": ("err",), "force": ("force",), "dist": ("d", "d_hat"), "u": ("u",)}


def plot_run(lines: dict[str, Line], path: str | os.PathLike, title: str, *, show_d: bool = True,
             d_hat_fed_back: bool = True, window: tuple[float, float] = (2.0, math.inf),
             notes: dict[str, str] | None = None, settle: float = SETTLE_S) -> None:
    """PNG in the paper's Figs. 5-8 layout from signals that may each have their own time base.

    lines: any of x1d, x1, err [m], force, d, d_hat [N], u [mA], each (t [s], y). A panel whose signals
    are all absent shows `notes[panel]` (e.g. which topic is missing) instead of a curve; the RMS and max
    error are printed for `window`.
    """
    notes = notes or {}
    has = {k: v for k, v in lines.items() if v is not None and len(v[0])}
    panels = ["pos", "err", "force"] + (["dist"] if show_d else []) + ["u"]
    fig = Figure(figsize=(7, 10 if show_d else 8.5), dpi=DPI)
    axs = fig.subplots(len(panels), 1, sharex=True)
    ax = dict(zip(panels, axs, strict=True))
    _position_panel(ax["pos"], has)
    _error_panel(ax["err"], has, window, settle)
    _signal_panel(ax["force"], has, "force", "C2", "N", "Force [N]", settle)
    if show_d:
        _disturbance_panel(ax["dist"], has, d_hat_fed_back, window, settle)
    _signal_panel(ax["u"], has, "u", "C4", "mA", "Current [mA]", settle)
    ax["u"].set_xlabel("Time [s]")
    for i, (name, a) in enumerate(ax.items()):
        a.set_title(f"({'abcde'[i]}) {_PANEL_TITLES[name]}", loc="left", fontsize=9)
        a.grid(True, lw=0.4, alpha=0.6)
        a.tick_params(labelbottom=True, labelsize=8)
        if not any(k in has for k in _PANEL_SIGNALS[name]):
            _note(a, notes.get(name, "no data"))
    ts = [v[0] for v in has.values()]
    if ts:
        axs[-1].set_xlim(min(float(t[0]) for t in ts), max(float(t[-1]) for t in ts))
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path)


def plot_adaptation(path: str | os.PathLike, title: str, t: np.ndarray, theta: np.ndarray,
                    bounds: tuple[float | None, float | None]) -> None:
    """PNG of the controller's flow-gain estimate theta_hat over time, with its projection bounds."""
    fig = Figure(figsize=(7, 3.2), dpi=DPI)
    ax = fig.subplots()
    ax.plot(t, theta, ".-", ms=4, lw=0.8, color="C0", label=r"$\hat\theta$ (controller diagnostics)")
    for b in bounds:
        if b is not None:
            ax.axhline(float(b), color="0.4", lw=0.8, ls=":")
    ax.axhline(1.0, color="0.7", lw=0.6)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("plant / model flow gain [-]")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def plot_timing(path: str | os.PathLike, title: str, periods: dict[str, Line], nominal_ms: float,
                latency: dict[str, np.ndarray], latency_note: str = "") -> None:
    """Loop-timing PNG: period histogram (log counts), period vs time, state-to-valve latency histogram.

    periods: label -> (t [s], period [ms]); latency: label -> latencies [ms] (empty: `latency_note` instead).
    """
    fig = Figure(figsize=(7, 8.5), dpi=DPI)
    ah, at, al = fig.subplots(3, 1)
    for i, (lab, (t, p)) in enumerate(periods.items()):
        if not len(p):
            continue
        lo, hi = float(np.min(p)), float(np.max(p))
        bins = np.linspace(lo - 1e-3, hi + 1e-3, 80) if hi - lo > 1e-6 else 10
        ah.hist(p, bins=bins, color=f"C{i}", alpha=0.6, label=f"{lab} (n = {len(p)})", log=True)
        at.plot(t, p, ".", ms=2, color=f"C{i}", label=lab)
    for a in (ah, at):
        if math.isfinite(nominal_ms):
            (a.axvline if a is ah else a.axhline)(nominal_ms, color="0.3", lw=0.8, ls=":")
        if periods and any(len(p) for _, p in periods.values()):
            a.legend(loc="upper right", fontsize=8)
        else:
            _note(a, "no state samples")
    ah.set_title("(a) Sample period histogram", loc="left", fontsize=9)
    ah.set_xlabel("Period [ms]")
    ah.set_ylabel("Count")
    at.set_title("(b) Sample period over time", loc="left", fontsize=9)
    at.set_xlabel("Time [s]")
    at.set_ylabel("Period [ms]")
    al.set_title("(c) Latency, state to valve current", loc="left", fontsize=9)
    shown = {k: v for k, v in latency.items() if len(v)}
    for i, (lab, v) in enumerate(shown.items()):
        al.hist(v, bins=60, color=f"C{i + 2}", alpha=0.6, label=f"{lab}: p50 {np.median(v):.3g} ms, "
                f"p99 {np.percentile(v, 99):.3g} ms", log=True)
    if shown:
        al.legend(loc="upper right", fontsize=8)
    else:
        _note(al, latency_note or "latency not derivable from this bag")
    al.set_xlabel("Latency [ms]")
    al.set_ylabel("Count")
    for a in (ah, at, al):
        a.grid(True, lw=0.4, alpha=0.6)
        a.tick_params(labelsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path)


def plot_dob_tf(rows: list[dict[str, float]], KP: float, KI: float, m: float, path: str | os.PathLike,
                rows_interval: list[dict[str, float]] | None = None) -> None:
    """Bode plot of d~/d like the paper's Fig. 3: derived H (solid), paper's (10) (dashed), measured (markers).

    rows: `measure_dob_response` output (d~ against d(t_k)); rows_interval: optional second measurement with
    reference="interval" (d~ against the hold-interval mean of d), drawn as crosses.
    """
    meas = [*rows, *(rows_interval or [])]
    wm = np.array([r["w"] for r in meas], dtype=float)
    lo = min(0.1, float(wm.min()) / 2) if len(wm) else 0.1
    hi = max(1e3, float(wm.max()) * 2) if len(wm) else 1e3
    w = np.logspace(math.log10(lo), math.log10(hi), 400)
    h_der = [error_tf(KP, KI, m, x) for x in w]
    h_pap = [error_tf_paper(KP, KI, x) for x in w]

    fig = Figure(figsize=(7, 6.5), dpi=DPI)
    am, ap = fig.subplots(2, 1, sharex=True)
    am.semilogx(w, [error_gain_db(h) for h in h_der], "C0-", lw=1.6,
                label=rf"derived $s^2/(s^2+\frac{{K_P}}{{m}}s+\frac{{K_I}}{{m}})$, m = {m:g} kg")
    am.semilogx(w, [error_gain_db(h) for h in h_pap], "C1--", lw=1.4, label=r"paper (10) $s^2/(s^2+K_Ps+K_I)$")
    ap.semilogx(w, [error_phase_deg(h) for h in h_der], "C0-", lw=1.6)
    ap.semilogx(w, [error_phase_deg(h) for h in h_pap], "C1--", lw=1.4)
    styles = ((rows, "ko", r"measured DOB, sampled: $d(t_k)-\hat d_k$"),
              (rows_interval or [], "C3x", r"measured DOB vs hold-interval mean of $d$"))
    for rr, fmt, lab in styles:
        if rr:
            wr = [r["w"] for r in rr]
            kw = {"ms": 6, "mew": 1.3, "mfc": "none"}
            am.semilogx(wr, [r["gain_db"] for r in rr], fmt, label=lab, **kw)
            ap.semilogx(wr, [r["phase_deg"] for r in rr], fmt, **kw)
    ph_max = max([185.0] + [r["phase_deg"] + 5 for r in meas])
    wd, wp = math.sqrt(KI / m), math.sqrt(KI)
    for wn, c in ((wd, "C0"), (wp, "C1")):
        for a in (am, ap):
            a.axvline(wn, color=c, lw=0.6, ls=":")
    ap.text(wd * 1.08, 20, rf"$\sqrt{{K_I/m}}$ = {wd:.1f}", color="C0", fontsize=8, va="bottom")
    ap.text(wp / 1.08, 20, rf"$\sqrt{{K_I}}$ = {wp:.1f}", color="C1", fontsize=8, ha="right", va="bottom")
    am.set_ylabel("Magnitude [dB]")
    am.set_ylim(-120, 10)
    am.legend(loc="lower right", fontsize=8)
    am.set_title(rf"DOB estimation error $\tilde d/d$:  $K_P$ = {KP:.4g},  $K_I$ = {KI:.4g}", fontsize=10)
    ap.set_ylabel("Phase [deg]")
    ap.set_ylim(-5, ph_max)
    ap.set_yticks(list(range(0, int(ph_max) + 1, 45)))
    ap.set_xlabel("Frequency [rad/s]")
    ap.set_xlim(lo, hi)
    for a in (am, ap):
        a.grid(True, which="both", lw=0.4, alpha=0.6)
    fig.tight_layout()
    fig.savefig(path)


def _running_max(t: np.ndarray, y: np.ndarray, window: float) -> np.ndarray:
    """max |y| over a centred window of `window` seconds (uniform sampling assumed)."""
    if len(t) < 2:
        return np.abs(y)
    half = max(1, round(window / (2.0 * (t[1] - t[0]))))
    pad = np.pad(np.abs(y), half, mode="edge")
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1).max(axis=1)


def plot_comparison(traces: dict[str, Trace], path: str | os.PathLike, settle: float = SETTLE_S,
                    window: float = 0.2) -> None:
    """Tracking error x1d - x1 [mm] of several runs: linear (top), envelope on a log axis (bottom)."""
    fig = Figure(figsize=(7, 7.5), dpi=DPI)
    al, ag = fig.subplots(2, 1, sharex=True)
    late_max: list[float] = []
    env_min: list[float] = []
    tmax = 0.0
    for i, (case, tr) in enumerate(traces.items()):
        t = np.asarray(tr.t, dtype=float)
        e = 1e3 * (np.asarray(tr.x1d, dtype=float) - np.asarray(tr.x1, dtype=float))
        if not len(t):
            continue
        tmax = max(tmax, float(t[-1]))
        rms, emax, _ = _rms_max(t, e, 2.0)
        name = CASE_TITLES.get(case, f"Case {case}").split(":")[0]
        lab = f"{name}: RMS {rms:.3g} mm, max {emax:.3g} mm"
        al.plot(t, e, color=f"C{i}", lw=0.9, label=lab)
        env = _running_max(t, e, window)
        ag.semilogy(t, np.maximum(env, 1e-12), color=f"C{i}", lw=1.1)
        late = t >= settle
        if late.any():
            late_max.append(float(np.max(np.abs(e[late]))))
            env_min.append(float(np.min(env[late])))
    al.axhline(0.0, color="0.6", lw=0.5)
    if late_max and max(late_max) > 0:
        a = max(late_max)
        al.set_ylim(-1.1 * a, 1.1 * a)
        ag.set_ylim(max(min(env_min), 1e-9) / 2.0, 3.0 * a)
    al.yaxis.set_major_formatter(_mm_formatter())
    al.set_ylabel("Position error [mm]")
    al.set_title(r"(a) Position tracking error $x_{1d} - x_1$", loc="left", fontsize=9)
    ag.set_ylabel("Error envelope [mm]")
    ag.set_title(rf"(b) $\max|x_{{1d}} - x_1|$ over a {window:g} s window, log scale", loc="left", fontsize=9)
    ag.set_xlabel("Time [s]")
    ag.set_xlim(0.0, tmax if tmax > 0 else 1.0)
    for a in (al, ag):
        a.grid(True, which="both", lw=0.4, alpha=0.6)
        a.tick_params(labelbottom=True, labelsize=8)
    handles, labels = al.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=1, fontsize=8, title="RMS and max for t ≥ 2 s",
               title_fontsize=8, frameon=False)
    fig.suptitle("Tracking error of the cases", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.015 + 0.022 * (len(labels) + 1), 1.0, 1.0))
    fig.savefig(path)


_EXPERIMENT_PANELS = {
    "pos": "Position tracking performance",
    "err": r"Position tracking error ($x_{1d} - x_1$)",
    "force": r"Force ($Ax_3$)",
    "dist": r"Estimated disturbance $\hat d$ (thin grey: the same run's force $Ax_3$)",
    "u": r"Control input ($u$)",
}

_RUN_COLORS = ("C3", "C0", "C2", "C4", "C1")  # the runs of `plot_experiment`, in order


def plot_experiment(runs: dict[str, dict[str, Line]], path: str | os.PathLike, title: str,
                    window: tuple[float, float] = (2.0, math.inf), settle: float = SETTLE_S) -> Figure:
    """PNG in the layout of the paper's experiment (Figs. 10-11): two or more runs overlaid, five panels.

    runs: label -> signals as for `plot_run` (x1d, x1, err [m], force, d_hat [N], u [mA]; each (t [s], y)).
    (a) x1d of the first run and x1 of each, (b) x1d - x1 with RMS and max over `window` in the legend,
    (c) A x3 with its max and min over `window` (asymmetric when the load's zero is not the actuator's),
    (d) d_hat with the run's own force beside it (the paper: d_hat close to the force, the mass being
    small), (e) u. Returns the figure (its five axes, for a caller that checks them)."""
    fig = Figure(figsize=(7.5, 11), dpi=DPI)
    axs = fig.subplots(len(_EXPERIMENT_PANELS), 1, sharex=True)
    ax = dict(zip(_EXPERIMENT_PANELS, axs, strict=True))
    err_lines: list[Line] = []
    scaled: dict[str, list[Line]] = {"force": [], "dist": [], "u": []}
    tmin, tmax = math.inf, -math.inf
    for i, (label, lines) in enumerate(runs.items()):
        has = {k: v for k, v in lines.items() if v is not None and len(v[0])}
        color, style = _RUN_COLORS[i % len(_RUN_COLORS)], "-" if i == 0 else "--"
        for t, _ in has.values():
            tmin, tmax = min(tmin, float(t[0])), max(tmax, float(t[-1]))
        if i == 0 and "x1d" in has:
            ax["pos"].plot(has["x1d"][0], 1e3 * has["x1d"][1], color="0.2", lw=1.6, label=r"$x_{1d}$")
        if "x1" in has:
            ax["pos"].plot(has["x1"][0], 1e3 * has["x1"][1], color=color, lw=0.9, ls=style, label=rf"$x_1$, {label}")
        if "err" in has:
            t, e = has["err"][0], 1e3 * has["err"][1]
            rms, emax, t0 = _rms_max(t, e, *window)
            ax["err"].plot(t, e, color=color, lw=0.8, alpha=0.7,
                           label=f"{label}: {_window_text(t0, window[1])} RMS {rms:.3g} mm, max {emax:.3g} mm")
            err_lines.append((t, e))
        if "force" in has:
            t, f = has["force"]
            late = f[(t >= window[0]) & (t <= window[1])]
            span = f": {_window_text(window[0], window[1])} max {np.max(late):+.0f} N, min {np.min(late):+.0f} N" \
                if len(late) else ""
            ax["force"].plot(t, f, color=color, lw=0.8, alpha=0.7, label=label + span)
            scaled["force"].append(has["force"])
        if "d_hat" in has:
            if "force" in has:
                ax["dist"].plot(*has["force"], color="0.75", lw=0.6)
                scaled["dist"].append(has["force"])
            ax["dist"].plot(*has["d_hat"], color=color, lw=1.0, ls=style, label=rf"$\hat d$, {label}")
            scaled["dist"].append(has["d_hat"])
        if "u" in has:
            ax["u"].plot(*has["u"], color=color, lw=0.8, alpha=0.7, label=label)
            scaled["u"].append(has["u"])
    ax["err"].axhline(0.0, color="0.6", lw=0.5)
    ax["err"].yaxis.set_major_formatter(_mm_formatter())
    if err_lines:
        _scale_after(ax["err"], err_lines, settle, "mm", headroom=0.35)
    for key, unit in (("force", "N"), ("dist", "N"), ("u", "mA")):
        if scaled[key]:
            _scale_after(ax[key], scaled[key], settle, unit, headroom=0.3)
    amp = max((float(np.nanmax(np.abs(line.get_ydata()))) for line in ax["pos"].get_lines()), default=0.0)
    if amp > 0 and math.isfinite(amp):
        ax["pos"].set_ylim(-1.15 * amp, 1.8 * amp)
    for key, ylabel in (("pos", "Position [mm]"), ("err", "Position error [mm]"), ("force", "Force [N]"),
                        ("dist", "Disturbance [N]"), ("u", "Current [mA]")):
        a = ax[key]
        a.set_ylabel(ylabel)
        a.set_title(f"({'abcde'[list(ax).index(key)]}) {_EXPERIMENT_PANELS[key]}", loc="left", fontsize=9)
        a.grid(True, lw=0.4, alpha=0.6)
        a.tick_params(labelbottom=True, labelsize=8)
        if any(not str(line.get_label()).startswith("_") for line in a.get_lines()):
            a.legend(loc="upper right", fontsize=7, ncol=1 if key in ("err", "force") else 2)
        if not a.get_lines():
            _note(a, "no data")
    if math.isfinite(tmin) and tmax > tmin:
        axs[-1].set_xlim(tmin, tmax)
    axs[-1].set_xlabel("Time [s]")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    return fig
