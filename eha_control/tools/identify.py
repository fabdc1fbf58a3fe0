"""``./eha.sh identify BAG [--window T0 T1] [--out OVERLAY.yaml]``: the model (7) and the load (6) from a bag.

Two stages. The first, an equation-error fit, gives the load, the friction and the flow gain per unit
of velocity; the second, a one-step prediction-error fit of the whole model, is what stays clear of
the hydraulic mode and gives every parameter with its standard error.

Stage 1. Both equations of (7) are linear in their parameters once filtered alike on both sides:

    mechanics  A*x3 = m*x2' + b*x2 + a*sgn(x2) + m_L*sin(r*x1)         (r by a 1-D search)
    pressure   x3'  = -alpha*x2 - beta*x3 + G*q,  q = sqrt(Ps - sgn(u)*x3)*u,  G = gamma*kv

Every signal is smoothed by the same zero-phase Gaussian kernel (sigma `SMOOTH_S` = 5 ms) and the
derivatives are those of the smoothed signals (the kernel's derivative), so the equations hold for
the filtered signals as they do for the raw ones. The kernel keeps what the controller works with
(a 15 Hz component loses 10 %, equally on both sides) and removes the hydraulic mode: at ~0.9 kHz it
is seen at the samples aliased near 86 Hz, where the kernel passes 2.6 %. Least squares per
equation; standard errors from the residual, with the samples counted as the filter's correlation
length allows (N_eff = N / (2 sqrt(pi) sigma)). A parameter whose standard error exceeds
`MAX_REL_SE` of its estimate (collinear regressors show so: the covariance carries the correlation)
is reported as not identifiable from this bag and left out of the overlay. A, Ps and kv are the run's
(geometry, supply set-point, the valve's datasheet); k is not fitted.

Why stage 1 cannot give the mass: the valve current is held over each period, and the steps of the
held current excite the hydraulic mode within the period; sampled, that response aliases into the
band with the wrong phase. The samples of A*x3 then carry, besides m*x2', a force (f_h/f_s)^2 as
large as the inertial one (measured: the mass came out at -0.87 kg for 0.75 kg, with a tight
interval). No filter removes it, because it is in the band.

Stage 2 therefore predicts each sample from the previous one: the model (7) with (6), integrated
over the period with the recorded held current (RK4, `SUBSTEPS`), all periods at once, from the
measured state. The within-period hydraulic response is then modelled, not aliased. The residuals
of x1, x2 and x3 (each scaled by its one-step increment's spread) are minimized by Levenberg-Marquardt
over all eight parameters from stage 1's values; standard errors from the Jacobian at the optimum.
Background and measurements: docs/identification.md.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.bag.mcap_io import read_bag_info
from eha_control.bag.metrics import bag_params, load_series
from eha_control.model.eha import rhs_arrays

SMOOTH_S = 0.005  # Gaussian smoothing sigma [s]
MAX_REL_SE = 0.05  # standard error above 5 % of the estimate: not identifiable from this bag
FLOOR_FORCE = 0.01  # a parameter that may be zero is identified (as ~0) if its uncertainty's force is below 1 %
MAX_PERIODS = 3000  # stage 2 uses at most this many periods, evenly strided (each prediction is independent)
R_RANGE = (1.0, 1000.0)  # search range of the load's rate r [rad/m]
SUBSTEPS = 20  # RK4 steps per period in the one-step prediction (as the simulator's plant)
LM_ITERATIONS = 30  # Levenberg-Marquardt iterations at most
NON_NEGATIVE = ("b", "beta")  # may be zero; never negative in the model
ALL = ("m", "b", "dist_a", "dist_m_L", "dist_r", "alpha", "beta", "G")
MIN_SAMPLES = 500  # fewer state samples in the window than this: nothing to fit
PAIR_TOLERANCE = 0.3  # two samples are one period apart when their stamps differ by dt within 30 % [-]
MIN_PAIR_FRACTION = 0.5  # fewer one-period pairs than this fraction of the samples: too many gaps to fit [-]
MECH = ("m", "b", "dist_a", "dist_m_L", "dist_r")
PRESS = ("alpha", "beta", "G")
UNITS = {"m": "kg", "b": "N s/m", "dist_a": "N", "dist_m_L": "N", "dist_r": "rad/m", "alpha": "Pa/m",
         "beta": "1/s", "G": "Pa/(s mA sqrt(Pa))", "gamma": "-", "G/alpha": "m/(s mA sqrt(Pa))"}


class IdentifyError(ValueError):
    """The bag cannot be fitted (missing topics, too short, no excitation): one line for the user."""


@dataclass
class Estimate:
    name: str
    value: float
    se: float  # standard error
    run_value: float | None  # what the run that made the bag used (the plant's value in a simulated bag)
    identifiable: bool
    why: str = ""  # when not identifiable

    @property
    def ci95(self) -> tuple[float, float]:
        return self.value - 1.96 * self.se, self.value + 1.96 * self.se


@dataclass
class Fit:
    estimates: dict[str, Estimate] = field(default_factory=dict)
    samples: int = 0
    window_s: tuple[float, float] = (0.0, 0.0)
    residual_rms: dict[str, float] = field(default_factory=dict)  # per equation, in its units
    series: dict[str, np.ndarray] = field(default_factory=dict)  # for the figure: t, measured, predicted


def gaussian_kernels(sigma_samples: float) -> tuple[np.ndarray, np.ndarray]:
    """The smoothing kernel and its derivative [1/sample], both normalized, truncated at 4 sigma."""
    half = int(math.ceil(4.0 * sigma_samples))
    k = np.arange(-half, half + 1, dtype=float)
    g = np.exp(-0.5 * (k / sigma_samples) ** 2)
    g /= g.sum()
    dg = -k / sigma_samples**2 * g  # d/dk of the normalized Gaussian
    dg -= dg.mean()  # exact zero response to a constant
    dg /= np.sum(k * dg)  # exact unit response to a ramp (convolution: y_n = sum_j dg_j x_(n-j))
    dg = -dg
    return g, dg


def filt_valid(x: np.ndarray, kern: np.ndarray) -> np.ndarray:
    """Convolution with a kernel centred on the sample (zero phase), 'valid' part only (no edge artefacts)."""
    return np.convolve(x, kern, mode="valid")


def _cov(res: np.ndarray, jac: np.ndarray, n_eff: float) -> np.ndarray:
    """Covariance of least-squares estimates with Jacobian `jac` and residual `res`, the samples
    counted as n_eff independent ones (the residual is correlated over the filter's length)."""
    dof = max(1.0, n_eff - jac.shape[1])
    s2 = float(res @ res) / len(res) * n_eff / dof
    return s2 * np.linalg.pinv(jac.T @ jac * (n_eff / len(res)))


def _lsq(y: np.ndarray, cols: np.ndarray, n_eff: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares y ~ cols @ p: estimates, their covariance, the residual RMS."""
    p, *_ = np.linalg.lstsq(cols, y, rcond=None)
    res = y - cols @ p
    return p, _cov(res, cols, n_eff), float(np.sqrt(np.mean(res**2)))


def _judge(names: tuple[str, ...], p: np.ndarray, cov: np.ndarray, run: dict[str, float | None],
           floor: dict[str, float] | None = None) -> dict[str, Estimate]:
    """Estimates with their standard errors; identifiable when the standard error is within MAX_REL_SE of
    the estimate or, for a parameter that may be zero, below its `floor` (an absolute size that does not
    matter: e.g. a damping whose force at the run's velocities is 1 % of the measured force). Collinear
    regressors show as large standard errors (the covariance carries the correlation); the strongest
    correlation partner is named with them."""
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = np.where(se > 0, se, 1.0)
    corr = cov / np.outer(d, d)
    floor = floor or {}
    out = {}
    for i, n in enumerate(names):
        why = ""
        if not (se[i] <= MAX_REL_SE * abs(p[i]) or se[i] <= floor.get(n, 0.0)):
            j = max((j for j in range(len(names)) if j != i), key=lambda j: abs(corr[i, j]))
            why = (f"standard error {se[i]:.3g} is more than {100 * MAX_REL_SE:g} % of the estimate "
                   f"(correlation {corr[i, j]:+.3f} with {names[j]}): too little excitation")
        out[n] = Estimate(n, float(p[i]), float(se[i]), run.get(n), not why, why)
    return out


def signals(bag: str | Path, window: tuple[float, float] | None) -> tuple[dict[str, np.ndarray], dict, float]:
    """x1, x2, x3, u on the state grid of the bag (u: the current applied over each period), the run's
    parameters and the sample period."""
    info = read_bag_info(bag)
    params, _source = bag_params(bag, info)
    if params is None:
        raise IdentifyError(f"{bag}: no parameters recorded in the bag (A, Ps and kv are needed)")
    s = load_series(bag)
    if not s["state"]:
        raise IdentifyError(f"{bag}: no /eha/state messages")
    if not s["applied"]:
        raise IdentifyError(f"{bag}: no /eha/applied_current messages (the current the valve got is needed)")
    pp = params.get("plant_node") or params.get("can_bridge_node") or {}
    model = {**params.get("controller_node", {}), **params.get("dob_node", {})}
    A = float(model.get("A", pp.get("A", math.nan)))
    dt = 1.0 / float(model.get("rate_hz", 1000.0))
    st = sorted(set((r[0], r[1], r[2], r[3]) for r in s["state"]))
    t_ns = np.array([r[0] for r in st], np.int64)
    x1, x2, x3 = (np.array([r[i] for r in st]) for i in (1, 2, 3))
    x3 = x3 / A
    lockstep = info["topics"].get("/clock", {}).get("count", 0) > 0
    ua = s["applied"]
    if lockstep:  # the plant publishes the current of period k after state k+1, one per period, in order
        u = np.array([v for _log, v in ua[: len(t_ns)]] + [0.0] * max(0, len(t_ns) - len(ua)))
    else:  # the latest applied current logged before the next state's log time
        logs = np.array([v[0] for v in ua], np.int64)
        vals = np.array([v[1] for v in ua])
        st_log = np.array(sorted(s["state_log"]), np.int64)
        nxt = np.append(st_log[1:], st_log[-1] + int(dt * 1e9))
        idx = np.searchsorted(logs, nxt, side="left") - 1
        u = np.where(idx >= 0, vals[np.clip(idx, 0, None)], 0.0)[: len(t_ns)]
    t = (t_ns - t_ns[0]) * 1e-9
    if window is not None:
        sel = (t >= window[0]) & (t <= window[1])
        t, x1, x2, x3, u = t[sel], x1[sel], x2[sel], x3[sel], u[sel]
    if len(t) < MIN_SAMPLES:
        raise IdentifyError(f"{bag}: {len(t)} state samples in the window; at least {MIN_SAMPLES} are needed")
    # a pair of samples one period apart is what stage 2 predicts; lost or bunched frames (a CAN path)
    # break the grid: only the pairs that are one period apart count, and stage 1 filters each
    # stretch of consecutive ones
    pair = one_period_pairs(t, dt)
    if np.mean(pair) < MIN_PAIR_FRACTION:
        raise IdentifyError(f"{bag}: only {100 * np.mean(pair):.0f} % of the state samples are one period from "
                            f"the next (lost or late frames; at least {100 * MIN_PAIR_FRACTION:.0f} % are needed): "
                            f"choose a --window with fewer gaps")
    return {"t": t, "x1": x1, "x2": x2, "x3": x3, "u": u, "pair": pair}, params, dt


def one_period_pairs(t: np.ndarray, dt: float) -> np.ndarray:
    """For each sample but the last: whether the next one is one period later (within PAIR_TOLERANCE)."""
    return np.abs(np.diff(t) - dt) <= PAIR_TOLERANCE * dt


def pair_mask(sig: dict[str, np.ndarray]) -> np.ndarray:
    """`sig`'s one-period pairs (`signals` gives them; signals without gaps: every pair)."""
    return sig["pair"] if "pair" in sig else np.ones(len(sig["x1"]) - 1, bool)


def segments(pair: np.ndarray, min_len: int) -> list[slice]:
    """The stretches of consecutive samples (every neighbour one period away) at least `min_len` long."""
    breaks = np.flatnonzero(~pair) + 1  # a new stretch starts after each broken pair
    edges = np.concatenate([[0], breaks, [len(pair) + 1]])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b - a >= min_len]


def fit(sig: dict[str, np.ndarray], params: dict[str, dict[str, Any]], dt: float) -> Fit:
    """Both regressions on the signals (see the module docstring)."""
    plant = params.get("plant_node", {})
    model = {**params.get("controller_node", {}), **params.get("dob_node", {})}
    Ps, kv = float(model["Ps"]), float(model["kv"])
    x1, x2, x3, u = sig["x1"], sig["x2"], sig["x3"], sig["u"]
    A = float(model["A"])
    if float(np.std(x2)) < 1e-4:
        raise IdentifyError("the piston hardly moves in this window (velocity std < 0.1 mm/s): nothing to fit; "
                            "record a run with the reference profile 'ident'")
    g, dg = gaussian_kernels(SMOOTH_S / dt)
    segs = segments(pair_mask(sig), 4 * len(g))
    if not segs:
        raise IdentifyError(f"no stretch of {4 * len(g)} consecutive samples (every frame one period after the "
                            "last) in this window: too many gaps to filter")

    def filt(x: np.ndarray, kern: np.ndarray) -> np.ndarray:  # stretch by stretch, concatenated
        return np.concatenate([filt_valid(x[sl], kern) for sl in segs])
    n_eff = len(filt(x1, g)) / (2.0 * math.sqrt(math.pi) * SMOOTH_S / dt)
    run = {n: (float(plant[n]) if n in plant else None) for n in (*MECH, "alpha", "beta")}
    if "gamma" in plant:
        run["G"] = float(plant["gamma"]) * float(plant.get("kv", kv))
    out = Fit(samples=len(x1), window_s=(float(sig["t"][0]), float(sig["t"][-1])))

    # mechanics, r by golden-section search of the residual (log r), the rest linear
    y_m = A * filt(x3, g)
    base = np.column_stack([filt(x2, dg) / dt, filt(x2, g), filt(np.sign(x2), g)])

    def rss(log_r: float) -> float:
        cols = np.column_stack([base, filt(np.sin(math.exp(log_r) * x1), g)])
        p, *_ = np.linalg.lstsq(cols, y_m, rcond=None)
        r_ = y_m - cols @ p
        return float(r_ @ r_)
    grid = np.linspace(math.log(R_RANGE[0]), math.log(R_RANGE[1]), 120)
    vals = [rss(v) for v in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(0, i - 1)], grid[min(len(grid) - 1, i + 1)]
    for _ in range(60):
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        lo, hi = (lo, m2) if rss(m1) < rss(m2) else (m1, hi)
    r = math.exp(0.5 * (lo + hi))
    cols = np.column_stack([base, filt(np.sin(r * x1), g)])
    p, _, rms_m = _lsq(y_m, cols, n_eff)
    # covariance of all five by the Jacobian at the optimum (Gauss-Newton: r enters through m_L sin(r x1))
    jac = np.column_stack([cols, p[3] * filt(x1 * np.cos(r * x1), g)])
    pm = np.append(p, r)
    out.estimates.update(_judge(MECH, pm, _cov(y_m - cols @ p, jac, n_eff), run,
                                {"b": FLOOR_FORCE * float(np.std(y_m)) / max(float(np.std(x2)), 1e-12)}))
    out.residual_rms["mechanics [N]"] = rms_m

    # pressure: flow term centred on the sample (the current is held over [t_k, t_k+1])
    q = np.sqrt(np.maximum(Ps - np.sign(u) * x3, 0.0)) * u
    q_c = 0.5 * (q + np.concatenate([[q[0]], q[:-1]]))
    y_p = filt(x3, dg) / dt
    cols_p = np.column_stack([-filt(x2, g), -filt(x3, g), filt(q_c, g)])
    pp, cov_p, rms_p = _lsq(y_p, cols_p, n_eff)
    out.estimates.update(_judge(PRESS, pp, cov_p, run))
    out.residual_rms["pressure [Pa/s]"] = rms_p
    # the flow gain per unit of velocity is what the law uses (u ~ alpha*v/(G sqrt(dp))): its ratio is
    # identified even when alpha and G are not apart (motion dominates the flow)
    ratio = pp[2] / pp[0]
    var = (cov_p[2, 2] / pp[0] ** 2 + pp[2] ** 2 * cov_p[0, 0] / pp[0] ** 4 - 2 * pp[2] * cov_p[0, 2] / pp[0] ** 3)
    se_r = math.sqrt(max(var, 0.0))
    run_ratio = run["G"] / run["alpha"] if run.get("G") and run.get("alpha") else None
    ok = se_r <= MAX_REL_SE * abs(ratio)
    out.estimates["G/alpha"] = Estimate("G/alpha", ratio, se_r, run_ratio, ok,
                                        "" if ok else "too little excitation")
    half = len(g) // 2
    tt = np.concatenate([sig["t"][sl][half: len(sig["t"][sl]) - half] for sl in segs])
    out.series = {"t": tt, "force": y_m, "force_fit": cols @ p, "flow": y_p, "flow_fit": cols_p @ pp}

    # stage 2: one-step prediction error over the whole model, from stage 1's load, friction and flow
    # gain per velocity, and the run's mass, damping, alpha and beta
    e1 = out.estimates
    alpha0 = float(model["alpha"])
    th0 = np.array([float(model["m"]), max(float(model.get("b", 0.0)), 1.0), e1["dist_a"].value,
                    e1["dist_m_L"].value, e1["dist_r"].value, alpha0, float(model["beta"]), ratio * alpha0])
    th, cov, rms = prediction_fit(sig, th0, A, Ps, dt, float(model.get("k", 0.0)))  # k: the run's
    f_rms = float(np.std(A * x3))
    floor = {"b": FLOOR_FORCE * f_rms / max(float(np.std(x2)), 1e-12),
             "beta": FLOOR_FORCE * float(np.std(alpha0 * x2)) / max(float(np.std(x3)), 1e-12)}
    out.estimates = _judge(ALL, th, cov, run, floor)
    ratio2 = th[7] / th[5]
    var2 = cov[7, 7] / th[5] ** 2 + th[7] ** 2 * cov[5, 5] / th[5] ** 4 - 2 * th[7] * cov[5, 7] / th[5] ** 3
    se2 = math.sqrt(max(var2, 0.0))
    ok2 = se2 <= MAX_REL_SE * abs(ratio2)
    out.estimates["G/alpha"] = Estimate("G/alpha", ratio2, se2, run_ratio, ok2, "" if ok2 else "too little excitation")
    out.residual_rms.update(rms)
    return out


def predict(th: np.ndarray, x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, u: np.ndarray, A: float,
            Ps: float, dt: float, k: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-step predictions of every sample from the one before, th = ALL's values (the model's rhs,
    vectorized over all periods)."""
    m, b, a, mL, r, alpha, beta, G = th

    def f(y1: np.ndarray, y2: np.ndarray, y3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return rhs_arrays(m, A, k, b, Ps, alpha, beta, G, a, mL, r, y1, y2, y3, u)
    h = dt / SUBSTEPS
    y1, y2, y3 = x1.copy(), x2.copy(), x3.copy()
    for _ in range(SUBSTEPS):
        k1 = f(y1, y2, y3)
        k2 = f(y1 + 0.5 * h * k1[0], y2 + 0.5 * h * k1[1], y3 + 0.5 * h * k1[2])
        k3 = f(y1 + 0.5 * h * k2[0], y2 + 0.5 * h * k2[1], y3 + 0.5 * h * k2[2])
        k4 = f(y1 + h * k3[0], y2 + h * k3[1], y3 + h * k3[2])
        y1 = y1 + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y2 = y2 + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        y3 = y3 + h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return y1, y2, y3


def prediction_fit(sig: dict[str, np.ndarray], th0: np.ndarray, A: float, Ps: float, dt: float, k: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Levenberg-Marquardt on the scaled one-step residuals; estimates, covariance, residual RMS."""
    x1, x2, x3, u = sig["x1"], sig["x2"], sig["x3"], sig["u"]
    pairs = np.flatnonzero(pair_mask(sig))  # k: samples k and k+1 one period apart
    pairs = pairs[::max(1, math.ceil(len(pairs) / MAX_PERIODS))]
    now = tuple(v[pairs] for v in (x1, x2, x3, u))
    nxt = tuple(v[pairs + 1] for v in (x1, x2, x3))
    scale = [max(float(np.std(b - a)), 1e-30) for a, b in zip(now, nxt)]
    pscale = np.where(np.abs(th0) > 0, np.abs(th0), 1.0)  # parameters relative to the start

    def res(z: np.ndarray) -> np.ndarray:
        pred = predict(z * pscale, *now, A, Ps, dt, k)
        return np.concatenate([(p - y) / s for p, y, s in zip(pred, nxt, scale)])
    z = np.ones(len(th0))
    r0 = res(z)
    cost = float(r0 @ r0)
    lam = 1e-3
    for _ in range(LM_ITERATIONS):
        jac = np.column_stack([(res(z + dz) - r0) / 1e-6 for dz in np.eye(len(z)) * 1e-6])
        jtj, g = jac.T @ jac, jac.T @ r0
        improved = False
        while lam < 1e12:
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-30), -g)
            r1 = res(z + step)
            c1 = float(r1 @ r1)
            if math.isfinite(c1) and c1 < cost:
                z, r0, lam, improved = z + step, r1, lam * 0.3, True
                done = cost - c1 < 1e-10 * cost
                cost = c1
                break
            lam *= 10.0
        if not improved or done:
            break
    jac = np.column_stack([(res(z + dz) - r0) / 1e-6 for dz in np.eye(len(z)) * 1e-6])
    n = len(r0)
    s2 = cost / max(1, n - len(z))
    cov_z = s2 * np.linalg.pinv(jac.T @ jac)
    th = z * pscale
    cov = cov_z * np.outer(pscale, pscale)
    k = len(nxt[0])
    rms = {f"one-step {name} [{unit}]": float(np.sqrt(np.mean((r0[i * k:(i + 1) * k] * scale[i]) ** 2)))
           for i, (name, unit) in enumerate((("x1", "m"), ("x2", "m/s"), ("x3", "Pa")))}
    return th, cov, rms


def overlay(fit_: Fit, params: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The params-file overlay for the model (DOB and controller sections; the plant keeps its own):
    every identified parameter; gamma from G (kv is the run's), or, when only G/alpha is identified,
    from it with alpha kept at the run's value."""
    e = fit_.estimates
    model = {**params.get("controller_node", {}), **params.get("dob_node", {})}
    kv = float(model["kv"])
    vals: dict[str, float] = {}
    for n in ("m", "b", "alpha", "beta"):
        if e[n].identifiable and (e[n].value > 0.0 or n in NON_NEGATIVE):
            # a damping or leakage estimated below zero but within its interval of it is zero (the model
            # does not take negative ones); one significantly below zero is left out
            if e[n].value >= -1.96 * e[n].se:
                vals[n] = max(e[n].value, 0.0)
    if e["G"].identifiable:
        vals["gamma"] = e["G"].value / kv
    elif e["G/alpha"].identifiable:
        alpha = vals.get("alpha", float(model["alpha"]))
        vals["gamma"] = e["G/alpha"].value * alpha / kv
    vals = {k: float(f"{v:.6g}") for k, v in vals.items()}
    return {"dob_node": {"ros__parameters": dict(vals)}, "controller_node": {"ros__parameters": dict(vals)}}


def write_overlay(fit_: Fit, params: dict[str, dict[str, Any]], path: Path, origin: str) -> None:
    """The overlay, with the identified load (6) as comments: the DOB estimates the load, so it is no
    parameter of the DOB or the controller (a simulated plant takes it as plant_node dist_*)."""
    e = fit_.estimates
    load = [f"#   {n}: {e[n].value:.6g}  # +- {1.96 * e[n].se:.2g} (95 %)" for n in ("dist_a", "dist_m_L", "dist_r")
            if e[n].identifiable]
    text = (f"# The model identified by {origin}: for ./eha.sh run --params, replay --rerun --params, robustness\n"
            "# --params. Only the parameters the bag identifies are set; the rest stay as configured.\n")
    if load:
        text += ("# The load (6) identified with it (plant_node parameters of a simulated plant):\n"
                 + "\n".join(load) + "\n")
    path.write_text(text + yaml.safe_dump(overlay(fit_, params), sort_keys=False))


def table(fit_: Fit) -> str:
    lines = ["| parameter | estimate | 95 % interval | the run's value | |", "|---|---|---|---|---|"]
    for e in fit_.estimates.values():
        lo, hi = e.ci95
        run = f"{e.run_value:.5g}" if e.run_value is not None else "-"
        if e.identifiable:
            err = f" ({100 * (e.value / e.run_value - 1):+.1f} %)" if e.run_value else ""
            lines.append(f"| {e.name} [{UNITS.get(e.name, '')}] | {e.value:.5g} | {lo:.5g} .. {hi:.5g} "
                         f"| {run}{err} | |")
        else:
            lines.append(f"| {e.name} [{UNITS.get(e.name, '')}] | not identifiable | | {run} | {e.why} |")
    return "\n".join(lines)


def figure(fit_: Fit, path: Path, title: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), dpi=110)
    a1, a2 = fig.subplots(2, 1, sharex=True)
    s = fit_.series
    a1.plot(s["t"], s["force"], lw=0.8, label="A·x3 (measured, filtered)")
    a1.plot(s["t"], s["force_fit"], lw=0.8, ls="--", label="identified mechanics")
    a1.set_ylabel("Force [N]")
    a1.legend(fontsize=8, loc="upper right")
    a2.plot(s["t"], s["flow"] * 1e-6, lw=0.8, label="x3' (measured, filtered)")
    a2.plot(s["t"], s["flow_fit"] * 1e-6, lw=0.8, ls="--", label="identified pressure equation")
    a2.set_ylabel("x3' [MPa/s]")
    a2.set_xlabel("Time [s]")
    a2.legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def run_cli(args: argparse.Namespace) -> int:
    bag = Path(args.bag)
    if not bag.is_file():
        print(f"eha.sh identify: no such bag: {bag}", file=sys.stderr)
        return 2
    window = tuple(args.window) if args.window else None
    if window is not None and not window[1] > window[0] >= 0.0:
        print("eha.sh identify: --window needs 0 <= T0 < T1 [s]", file=sys.stderr)
        return 2
    try:
        sig, params, dt = signals(bag, window)
        f = fit(sig, params, dt)
    except (ValueError, OSError, KeyError) as exc:  # IdentifyError, a file that is no MCAP bag, a missing param
        print(f"eha.sh identify: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else bag.with_name(bag.stem + "-model.yaml")
    write_overlay(f, params, out, f"./eha.sh identify {bag.name} ({f.window_s[0]:.2f}-{f.window_s[1]:.2f} s, "
                                  f"{f.samples} samples)")
    fig_path = out.with_suffix(".png")
    figure(f, fig_path, f"identify {bag.name}: filtered measurements and the identified model")
    print(f"identified from {bag} ({f.samples} samples, {f.window_s[0]:.2f}-{f.window_s[1]:.2f} s):")
    print(table(f))
    print("residual RMS: " + ", ".join(f"{k} {v:.4g}" for k, v in f.residual_rms.items()))
    missing = [e.name for e in f.estimates.values() if not e.identifiable]
    if missing:
        print(f"not identifiable from this bag (not in the overlay): {', '.join(missing)}")
    print(f"wrote {out} (model overlay: ./eha.sh run --params, replay --rerun --params, robustness --params) "
          f"and {fig_path}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="a bag in the contract (lockstep, realtime or CAN)")
    p.add_argument("--window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="fit over this part of the run [s from the first state]")
    p.add_argument("--out", help="the model overlay to write (default: BAG-model.yaml, figure beside it)")
