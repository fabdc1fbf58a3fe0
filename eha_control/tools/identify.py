"""``./eha.sh identify BAG [--window T0 T1] [--out OVERLAY.yaml]``: the model (7) and the load (6) from a bag.

Two stages. The first, an equation-error fit, gives the load, the friction and the flow gain per unit
of velocity; the second, a one-step prediction-error fit of the whole model, is what stays clear of
the hydraulic mode and gives every parameter with its standard error.

Stage 1. Both equations of (7) are linear in their parameters once filtered alike on both sides:

    mechanics  A*x3 = m*x2' + b*x2 + a*sgn(x2) + m_L*sin(r*x1)         (r by a 1-D search)
    pressure   x3'  = -alpha*x2 - beta*x3 + G*q,  q = sqrt(Ps - sgn(u)*x3)*u,  G = gamma*kv

Every signal is smoothed by the same zero-phase Gaussian kernel (scipy's gaussian_filter1d, sigma
`SMOOTH_S` = 5 ms) and the derivatives are those of the smoothed signals (the kernel's derivative), so
the equations hold for the filtered signals as they do for the raw ones. The kernel keeps what the
controller works with (a 15 Hz component loses 10 %, equally on both sides) and removes the hydraulic
mode. Least squares per equation: stage 1 gives stage 2 its starting point and the figure. A, Ps
and kv are the run's (geometry, supply set-point, the valve's datasheet); k is not fitted.

Why stage 1 cannot give the mass: the valve current is held over each period, and the steps of the
held current excite the hydraulic mode within the period; sampled, that response aliases into the
band with the wrong phase. The samples of A*x3 then carry, besides m*x2', a force (f_h/f_s)^2 as
large as the inertial one (measured: the mass came out at -0.87 kg for 0.75 kg, with a tight
interval). No filter removes it, because it is in the band.

Stage 2 therefore predicts each sample from the previous one: the model (7) with (6), integrated
over the period with the recorded held current (RK4, `SUBSTEPS`, x3 clamped to the supply as in the
plant), all periods at once, from the measured state. The within-period hydraulic response is then
modelled, not aliased. Periods near a velocity reversal are left out (`no_reversal`). The residuals
of x1, x2 and x3 (each scaled by its one-step increment's spread) are minimized by scipy's
least_squares over all eight parameters from stage 1's values.

Stage 3 (the default, `--method output-error`; `one-step` stops after stage 2): stage 2 starts each
prediction from the measured, noisy state, so sensor noise biases its estimates (errors in the
variables). Stage 3 simulates the model over short windows between reversals (`shooting_windows`),
each from its own fitted initial state, and fits the parameters and all window states together to the
measured x1 and x3 (multiple shooting; least_squares with the Jacobian's sparsity; `output_error_fit`):
the noise is then an output error only. Its intervals are the sandwich over the windows' scores with
the states profiled out (`window_terms`, `window_cov`); its residuals, white sensor noise if the model
holds, are tested for whiteness (`whiteness`): when they are not, the model's structure limits the fit
(`Fit.structure_limited`) and identify says so.

Intervals of stage 2: the residuals are not white (model error and noise carry over from one period to the
next), so the covariance is the sandwich with the Newey-West long-run covariance of the scores
(`hac_cov`), not the Jacobian's s^2 (J'J)^-1. Sensor noise in the measured starting states biases
the estimates (errors in the variables), which no interval of this kind covers: docs/identification.md
measures by how much. A parameter whose standard error exceeds `MAX_REL_SE` of its estimate is reported as
not identifiable and left out of the overlay. Background and measurements: docs/identification.md.
"""
from __future__ import annotations

import argparse
import itertools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import least_squares, minimize_scalar
from scipy.signal import savgol_filter
from scipy.sparse import csr_matrix

from eha_control.bag.mcap_io import read_bag_info, read_messages
from eha_control.bag.metrics import bag_params, load_series
from eha_control.model.eha import rhs_arrays

SMOOTH_S = 0.005  # Gaussian smoothing sigma [s]
MAX_REL_SE = 0.05  # standard error above 5 % of the estimate: not identifiable from this bag
FLOOR_FORCE = 0.01  # a parameter that may be zero is identified (as ~0) if its uncertainty's force is below 1 %
MAX_PERIODS = 3000  # stage 2 uses at most this many periods, evenly strided (each prediction is independent)
R_RANGE = (1.0, 1000.0)  # search range of the load's rate r [rad/m]
SUBSTEPS = 20  # RK4 steps per period in the one-step prediction (as the simulator's plant)
LSQ_XTOL = 1e-10  # the prediction fit stops at steps below this, relative to the scaled parameters [-]
LSQ_MAX_EVALS = 400  # residual evaluations of the prediction fit at most (least_squares' max_nfev)
TRUNCATE = 4.0  # the smoothing kernel's half-length [sigma]
HAC_MAX_RHO = 0.99  # the scores' lag-1 correlation taken at most this in the bandwidth rule [-]
NON_NEGATIVE = ("b", "beta")  # may be zero; never negative in the model
ALL = ("m", "b", "dist_a", "dist_m_L", "dist_r", "alpha", "beta", "G")
REVERSAL_MARGIN = 1.0  # clear of a reversal: |x2| above this many std of its one-period change [-]
CAN_BRIDGE_STATUS = "eha/can_bridge"  # the CAN bridge's diagnostics status name
DIAG_SCAN = 50  # /diagnostics messages looked at for it
VELOCITY_WINDOW = 7  # samples of the centred derivative of a CAN bag's encoder positions (a cubic fit)
MIN_SAMPLES = 500  # fewer state samples in the window than this: nothing to fit
PAIR_TOLERANCE = 0.3  # two samples are one period apart when their stamps differ by dt within 30 % [-]
MIN_PAIR_FRACTION = 0.5  # fewer one-period pairs than this fraction of the samples: too many gaps to fit [-]
MECH = ("m", "b", "dist_a", "dist_m_L", "dist_r")
METHODS = ("output-error", "one-step")  # identify's --method; the first is the default
OE_WINDOW = 50  # samples per window of the output-error fit at most (50 ms at 1 kHz) [-]
OE_MIN_WINDOW = 10  # shorter stretches between reversals and gaps are left out of it [-]
OE_OUTPUTS = (0, 2)  # the states it compares with the measurements: x1 and x3 (x2 of a CAN bag is x1's derivative)
OE_MAX_EVALS = 300  # residual evaluations per pass of the output-error fit at most (least_squares' max_nfev)
OE_FTOL = 1e-12  # its relative cost-change tolerance (least_squares' ftol; xtol is LSQ_XTOL) [-]
WHITE_LAGS = 10  # residual autocorrelation lags of the whiteness test (Ljung-Box) [-]
WHITE_P = 1e-3  # below this p-value the residuals are not white: the model's structure limits the fit [-]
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
    method: str = METHODS[0]
    whiteness: dict[str, float] = field(default_factory=dict)  # per compared state: the residuals' Ljung-Box p
    command_delay: float = 0.0  # from each sample to the valve's change to its current, as given [s]

    @property
    def structure_limited(self) -> bool:
        """Whether the residuals are not white: what the model (7) lacks shows in them, and the intervals
        (which cover the noise, not a structural bias) may miss."""
        return any(p < WHITE_P for p in self.whiteness.values())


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
    lockstep = lockstep_info(info)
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
    if recorded_over_can(bag):  # x2 is the bridge's estimate, which lags: the encoder's own derivative
        x2 = encoder_velocity(x1, pair, dt, x2)
    return {"t": t, "x1": x1, "x2": x2, "x3": x3, "u": u, "pair": pair}, params, dt


def with_command_delay(sig: dict[str, np.ndarray], delay: float, dt: float) -> dict[str, np.ndarray]:
    """The signals with the valve's current for a command delay [s]: the command of sample j (sig["u"][j], sent
    in answer to it) reaches the valve `delay` after that sample. Over period i (sample i to i + 1) the valve
    then has the command of sample i - q - 1 for the first n_early substeps and that of sample i - q for the
    rest (q = floor(delay / dt), n_early the remainder on the substep grid); 0 gives the signals unchanged. The
    first q + 1 periods of the window take its first command for those before it."""
    if delay < 0.0 or not math.isfinite(delay):
        raise IdentifyError(f"--command-delay must be >= 0 s, got {delay}")
    steps = round(delay / dt * SUBSTEPS)
    q, ne = divmod(steps, SUBSTEPS)
    if steps == 0:
        return sig
    cmd = sig["u"]
    now = np.concatenate([np.full(q, cmd[0]), cmd[: len(cmd) - q]]) if q else cmd
    early = np.concatenate([[now[0]], now[:-1]])
    out = dict(sig)
    out["u"], out["u_early"], out["n_early"] = now, early, np.full(len(cmd), ne, np.int64)
    return out


def held_mean(sig: dict[str, np.ndarray]) -> np.ndarray:
    """The valve current averaged over each period (with a command delay: its two pieces weighted)."""
    if "u_early" not in sig:
        return sig["u"]
    w = sig["n_early"] / SUBSTEPS
    return w * sig["u_early"] + (1.0 - w) * sig["u"]


def recorded_command_delay(bag: str | Path, params: dict[str, dict[str, Any]]) -> tuple[float, str]:
    """The command delay the run was configured with [s] and where it comes from: 0 in lockstep (the plant
    applies each command at its sample), the CAN bridge's `tx_offset` (its VALVE_CMD after each ENCODER
    frame), else the controller's `command_delay` (a realtime simulation)."""
    if lockstep_bag(bag):
        return 0.0, "lockstep bag"
    bridge = params.get("can_bridge_node", {})
    if bridge and bool(bridge.get("tx_phase_lock", False)) and "tx_offset" in bridge:
        return float(bridge["tx_offset"]), "the CAN bridge's tx_offset"
    return float(params.get("controller_node", {}).get("command_delay", 0.0)), "the controller's command_delay"


def lockstep_bag(bag: str | Path) -> bool:
    """Whether the bag is of a lockstep run (it has /clock): its plant applied each command at its sample."""
    return lockstep_info(read_bag_info(bag))


def lockstep_info(info: dict[str, Any]) -> bool:
    """`lockstep_bag` from the bag's summary (`read_bag_info`)."""
    return info["topics"].get("/clock", {}).get("count", 0) > 0


def recorded_over_can(bag: str | Path) -> bool:
    """Whether the bag's states came from the CAN bridge (its diagnostics status is in the bag)."""
    for i, (_tp, _ty, _log, msg) in enumerate(read_messages(bag, topics=["/diagnostics"])):
        if any(st.name == CAN_BRIDGE_STATUS for st in msg.status):
            return True
        if i >= DIAG_SCAN:
            break
    return False


def encoder_velocity(x1: np.ndarray, pair: np.ndarray, dt: float, fallback: np.ndarray) -> np.ndarray:
    """The velocity at each sample from the positions around it: scipy's Savitzky-Golay derivative (a
    cubic over `VELOCITY_WINDOW` samples, centred: no lag, unlike a recursive estimator), stretch by
    stretch of one-period samples; `fallback` where a stretch is too short."""
    v = fallback.copy()
    for sl in segments(pair, VELOCITY_WINDOW):
        v[sl] = savgol_filter(x1[sl], VELOCITY_WINDOW, 3, deriv=1, delta=dt)
    return v


def one_period_pairs(t: np.ndarray, dt: float) -> np.ndarray:
    """For each sample but the last: whether the next one is one period later (within PAIR_TOLERANCE)."""
    return np.abs(np.diff(t) - dt) <= PAIR_TOLERANCE * dt


def pair_mask(sig: dict[str, np.ndarray]) -> np.ndarray:
    """`sig`'s one-period pairs (`signals` gives them; signals without gaps: every pair)."""
    return sig["pair"] if "pair" in sig else np.ones(len(sig["x1"]) - 1, bool)


def no_reversal(x2: np.ndarray) -> np.ndarray:
    """For each sample but the last: whether the velocity stays clear of zero over the period (|x2| at
    both ends above `REVERSAL_MARGIN` standard deviations of its one-period change). Near a reversal the
    friction a*sgn(x2) switches within the period, where the prediction's residual is not smooth in the
    parameters (a small change moves the switch across a substep): such periods give the fit local
    minima (measured: the mass 0.7 % off on noise-free data) and are left out."""
    margin = REVERSAL_MARGIN * float(np.std(np.diff(x2)))
    return np.minimum(np.abs(x2[:-1]), np.abs(x2[1:])) > margin


def segments(pair: np.ndarray, min_len: int) -> list[slice]:
    """The stretches of consecutive samples (every neighbour one period away) at least `min_len` long."""
    breaks = np.flatnonzero(~pair) + 1  # a new stretch starts after each broken pair
    edges = np.concatenate([[0], breaks, [len(pair) + 1]])
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b - a >= min_len]


def smooth(x: np.ndarray, segs: list[slice], sigma: float, order: int = 0) -> np.ndarray:
    """x smoothed by the zero-phase Gaussian of `sigma` samples (scipy's gaussian_filter1d, truncated at
    `TRUNCATE` sigma; `order` 1: its derivative, per sample), stretch by stretch, each stretch without the
    kernel's radius at both ends (no edge artefacts), concatenated."""
    h = kernel_radius(sigma)
    return np.concatenate([gaussian_filter1d(x[sl], sigma, order=order, truncate=TRUNCATE)[h: len(x[sl]) - h]
                           for sl in segs])


def kernel_radius(sigma: float) -> int:
    """Half-length of the smoothing kernel [samples] (scipy's rule for `truncate`)."""
    return int(TRUNCATE * sigma + 0.5)


def _lsq(y: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares y ~ cols @ p: the estimates and the residual RMS."""
    p, *_ = np.linalg.lstsq(cols, y, rcond=None)
    return p, float(np.sqrt(np.mean((y - cols @ p) ** 2)))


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


def _ratio(th: np.ndarray, cov: np.ndarray, run_ratio: float | None) -> Estimate:
    """G/alpha with its standard error (first order): the flow gain per unit of velocity, what the law
    uses (u ~ alpha*v/(G sqrt(dp))), identified even when alpha and G are not apart."""
    i, j = ALL.index("G"), ALL.index("alpha")
    ratio = th[i] / th[j]
    grad = np.zeros(len(th))
    grad[i], grad[j] = 1.0 / th[j], -th[i] / th[j] ** 2
    se = math.sqrt(max(float(grad @ cov @ grad), 0.0))
    ok = se <= MAX_REL_SE * abs(ratio)
    return Estimate("G/alpha", float(ratio), se, run_ratio, ok, "" if ok else "too little excitation")


def _run_values(params: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """What the run used for the plant (a simulated bag's truth): ALL's names and G/alpha."""
    plant = params.get("plant_node", {})
    run: dict[str, float | None] = {n: (float(plant[n]) if n in plant else None) for n in (*MECH, "alpha", "beta")}
    kv = float(plant.get("kv", _model(params)["kv"]))
    run["G"] = float(plant["gamma"]) * kv if "gamma" in plant else None
    g, a = run["G"], run["alpha"]
    run["G/alpha"] = g / a if g and a else None
    return run


def _model(params: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The model the run's DOB and controller used (the starting point and the known A, Ps, kv, k)."""
    return {**params.get("controller_node", {}), **params.get("dob_node", {})}


def _stretches(sig: dict[str, np.ndarray], sigma: float) -> list[slice]:
    """The stretches stage 1 filters; an error when the piston hardly moves or none is long enough."""
    if float(np.std(sig["x2"])) < 1e-4:
        raise IdentifyError("the piston hardly moves in this window (velocity std < 0.1 mm/s): nothing to fit; "
                            "record a run with the reference profile 'ident'")
    n = 4 * (2 * kernel_radius(sigma) + 1)
    segs = segments(pair_mask(sig), n)
    if not segs:
        raise IdentifyError(f"no stretch of {n} consecutive samples (every frame one period after the "
                            "last) in this window: too many gaps to filter")
    return segs


def stage1(sig: dict[str, np.ndarray], segs: list[slice], A: float, Ps: float, dt: float
           ) -> tuple[np.ndarray, np.ndarray, Fit]:
    """Equation error on the smoothed signals: the mechanics (m, b, a, m_L, r) with r by a bounded 1-D
    search, the pressure equation (alpha, beta, G) linear; their residual RMS and the figure's series."""
    x1, x2, x3, u = sig["x1"], sig["x2"], sig["x3"], held_mean(sig)
    sigma = SMOOTH_S / dt

    def f(x: np.ndarray, order: int = 0) -> np.ndarray:
        return smooth(x, segs, sigma, order) / dt**order
    y_m = A * f(x3)
    base = np.column_stack([f(x2, 1), f(x2), f(np.sign(x2))])

    def mech(log_r: float) -> tuple[np.ndarray, np.ndarray, float]:
        cols = np.column_stack([base, f(np.sin(math.exp(log_r) * x1))])
        p, rms = _lsq(y_m, cols)
        return cols, p, rms
    lo, hi = math.log(R_RANGE[0]), math.log(R_RANGE[1])
    grid = np.linspace(lo, hi, 120)  # the residual has local minima in r: bracket the global one first
    i = int(np.argmin([mech(v)[2] for v in grid]))
    best = minimize_scalar(lambda v: mech(v)[2], bounds=(grid[max(0, i - 1)], grid[min(len(grid) - 1, i + 1)]),
                           method="bounded", options={"xatol": 1e-9})
    cols, p, rms_m = mech(float(best.x))
    # pressure: flow term centred on the sample (the current is held over [t_k, t_k+1])
    q = np.sqrt(np.maximum(Ps - np.sign(u) * x3, 0.0)) * u
    q_c = 0.5 * (q + np.concatenate([[q[0]], q[:-1]]))
    y_p = f(x3, 1)
    cols_p = np.column_stack([-f(x2), -f(x3), f(q_c)])
    pp, rms_p = _lsq(y_p, cols_p)
    h = kernel_radius(sigma)
    out = Fit(residual_rms={"mechanics [N]": rms_m, "pressure [Pa/s]": rms_p})
    out.series = {"t": np.concatenate([sig["t"][sl][h: len(sig["t"][sl]) - h] for sl in segs]),
                  "force": y_m, "force_fit": cols @ p, "flow": y_p, "flow_fit": cols_p @ pp}
    return np.append(p, math.exp(float(best.x))), pp, out


def fit(sig: dict[str, np.ndarray], params: dict[str, dict[str, Any]], dt: float, method: str = METHODS[0],
        command_delay: float = 0.0) -> Fit:
    """Stage 1 for the starting point, stage 2 (one-step prediction) and, by default, stage 3 (output
    error over short windows) for the estimates (see the module docstring), each period's current as it
    reached the valve `command_delay` [s] after the sample it answered (`with_command_delay`)."""
    if method not in METHODS:
        raise IdentifyError(f"unknown method {method!r}: one of {', '.join(METHODS)}")
    sig = with_command_delay(sig, command_delay, dt)
    model = _model(params)
    A, Ps, k = float(model["A"]), float(model["Ps"]), float(model.get("k", 0.0))  # k: the run's
    segs = _stretches(sig, SMOOTH_S / dt)
    pm, pp, out = stage1(sig, segs, A, Ps, dt)
    out.samples, out.window_s = len(sig["x1"]), (float(sig["t"][0]), float(sig["t"][-1]))
    # stage 2 from stage 1's load, friction and flow gain per velocity, and the run's m, b, alpha, beta
    alpha0 = float(model["alpha"])
    th0 = np.array([float(model["m"]), max(float(model.get("b", 0.0)), 1.0), pm[2], pm[3], pm[4], alpha0,
                    float(model["beta"]), pp[2] / pp[0] * alpha0])
    th, cov, rms = prediction_fit(sig, th0, A, Ps, dt, k)
    out.method = method
    if method == "output-error":
        th, cov, rms_oe, out.whiteness, oe_series = output_error_fit(sig, th, A, Ps, dt, k, size=th0)
        rms.update(rms_oe)
        out.series.update(oe_series)
    x2, x3 = sig["x2"], sig["x3"]
    floor = {"b": FLOOR_FORCE * float(np.std(A * x3)) / max(float(np.std(x2)), 1e-12),
             "beta": FLOOR_FORCE * float(np.std(alpha0 * x2)) / max(float(np.std(x3)), 1e-12)}
    run = _run_values(params)
    out.estimates = _judge(ALL, th, cov, run, floor)
    out.estimates["G/alpha"] = _ratio(th, cov, run["G/alpha"])
    out.residual_rms.update(rms)
    out.command_delay = command_delay
    return out


def predict(th: np.ndarray, x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, u: np.ndarray, A: float,
            Ps: float, dt: float, k: float = 0.0, u_early: np.ndarray | None = None,
            n_early: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-step predictions of every sample from the one before, th = ALL's values: the model's rhs,
    vectorized over all periods, RK4 with the plant's supply-pressure clamp after each substep; u_early over
    each period's first n_early substeps (a command delay; None: u over the whole period)."""
    m, b, a, mL, r, alpha, beta, G = th
    u_now = u

    def f(y1: np.ndarray, y2: np.ndarray, y3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return rhs_arrays(m, A, k, b, Ps, alpha, beta, G, a, mL, r, y1, y2, y3, u_now)
    h = dt / SUBSTEPS
    y1, y2, y3 = x1.copy(), x2.copy(), x3.copy()
    for step in range(SUBSTEPS):
        if u_early is not None and n_early is not None:
            u_now = np.where(step < n_early, u_early, u)
        k1 = f(y1, y2, y3)
        k2 = f(y1 + 0.5 * h * k1[0], y2 + 0.5 * h * k1[1], y3 + 0.5 * h * k1[2])
        k3 = f(y1 + 0.5 * h * k2[0], y2 + 0.5 * h * k2[1], y3 + 0.5 * h * k2[2])
        k4 = f(y1 + h * k3[0], y2 + h * k3[1], y3 + h * k3[2])
        y1 = y1 + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y2 = y2 + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        y3 = np.clip(y3 + h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]), -Ps, Ps)
    return y1, y2, y3


def prediction_fit(sig: dict[str, np.ndarray], th0: np.ndarray, A: float, Ps: float, dt: float, k: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """scipy's least_squares on the scaled one-step residuals, the parameters relative to `th0`:
    estimates, their covariance (`hac_cov`), the residual RMS per state."""
    pairs = np.flatnonzero(pair_mask(sig) & no_reversal(sig["x2"]))  # k: samples k and k+1 one period apart
    pairs = pairs[::max(1, math.ceil(len(pairs) / MAX_PERIODS))]
    now = (sig["x1"][pairs], sig["x2"][pairs], sig["x3"][pairs], sig["u"][pairs])
    early = (sig["u_early"][pairs], sig["n_early"][pairs]) if "u_early" in sig else (None, None)
    nxt = tuple(sig[n][pairs + 1] for n in ("x1", "x2", "x3"))
    scale = [max(float(np.std(b - a)), 1e-30) for a, b in zip(now, nxt)]
    pscale = np.where(np.abs(th0) > 0, np.abs(th0), 1.0)

    def res(z: np.ndarray) -> np.ndarray:
        pred = predict(z * pscale, *now, A, Ps, dt, k, *early)
        return np.concatenate([(p - y) / s for p, y, s in zip(pred, nxt, scale)])
    sol = least_squares(res, np.ones(len(th0)), method="lm", x_scale="jac", xtol=LSQ_XTOL, max_nfev=LSQ_MAX_EVALS)
    n = len(pairs)
    # the solver resolves each parameter to its step tolerance, not finer (noise-free data: no narrower)
    resolution = np.diag((LSQ_XTOL * (1.0 + np.abs(sol.x))) ** 2)
    cov = (hac_cov(sol.jac, sol.fun.reshape(3, n)) + resolution) * np.outer(pscale, pscale)
    rms = {f"one-step {name} [{unit}]": float(np.sqrt(np.mean((sol.fun[i * n:(i + 1) * n] * scale[i]) ** 2)))
           for i, (name, unit) in enumerate((("x1", "m"), ("x2", "m/s"), ("x3", "Pa")))}
    return sol.x * pscale, cov, rms


def shooting_windows(sig: dict[str, np.ndarray], max_len: int = OE_WINDOW, min_len: int = OE_MIN_WINDOW
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The output-error fit's windows: first samples and lengths. Each lies within a stretch of samples one
    period apart with no velocity reversal (`no_reversal`: the friction's switch would make the simulated
    residual non-smooth in the parameters); each stretch is cut into windows of `max_len` samples, and a rest
    shorter than `min_len` is left out. The windows share no sample."""
    usable = pair_mask(sig) & no_reversal(sig["x2"])
    starts: list[int] = []
    lengths: list[int] = []
    for sl in segments(usable, min_len):
        s = sl.start
        while sl.stop - s >= min_len:
            n = min(max_len, sl.stop - s)
            starts.append(s)
            lengths.append(n)
            s += n
    if not starts:
        raise IdentifyError(f"no stretch of {min_len} samples without a gap or a velocity reversal in this window: "
                            "nothing for the output-error fit (try --method one-step)")
    return np.array(starts, np.int64), np.array(lengths, np.int64)


def _oe_sparsity(lengths: np.ndarray, n_par: int) -> csr_matrix:
    """Which residual depends on which unknown: every residual on the n_par model parameters, those of
    window w (its samples' x1 rows, then its x3 rows, in `OE_OUTPUTS`' order) on w's three initial states."""
    n, nw = int(lengths.sum()), len(lengths)
    win = np.tile(np.repeat(np.arange(nw), lengths), len(OE_OUTPUTS))
    rows = np.arange(len(win))
    r = np.concatenate([np.repeat(rows, n_par), np.repeat(rows, 3)])
    c = np.concatenate([np.tile(np.arange(n_par), len(rows)), (n_par + 3 * win[:, None] + np.arange(3)).ravel()])
    return csr_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(OE_OUTPUTS) * n, n_par + 3 * nw))


def output_error_fit(sig: dict[str, np.ndarray], th0: np.ndarray, A: float, Ps: float, dt: float, k: float = 0.0,
                     size: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, float], dict[str, float], dict[str, np.ndarray]]:
    """Stage 3, multiple shooting: the model simulated over each window (`shooting_windows`) from its own
    initial state, the model parameters and every window's initial state fitted together to the measured
    x1 and x3 of its samples (scipy's least_squares, trust-region with the Jacobian's sparsity). No
    prediction starts from a measured state, so sensor noise is an output error and biases nothing.
    Two passes: each output scaled first by its one-step increment's spread, then by its residual RMS (the
    noise as the first pass leaves it). Returns the estimates, their covariance (`window_cov`), the
    residual RMS per output, its whiteness (`whiteness`) and the residuals for the figure. `size`: each
    parameter's typical size (default |th0|), below which its resolution is not taken finer (a parameter
    that starts at ~0, as b on noise-free data, is resolved to LSQ_XTOL of its size, not of ~0)."""
    from eha_sim.shooting import simulate_windows  # numba: the simulator's dependency, loaded when used

    starts, lengths = shooting_windows(sig)
    nw, n_par = len(starts), len(th0)
    idx = np.concatenate([np.arange(s, s + n) for s, n in zip(starts, lengths)])
    states = ("x1", "x2", "x3")
    meas = np.vstack([sig[states[i]][idx] for i in OE_OUTPUTS])
    x0_meas = np.column_stack([sig[n][starts] for n in states])
    xscale = np.array([max(float(np.std(np.diff(sig[n]))), 1e-30) for n in states])
    pscale = np.where(np.abs(th0) > 0, np.abs(th0), 1.0)
    u = np.ascontiguousarray(sig["u"], dtype=float)
    u_early = np.ascontiguousarray(sig.get("u_early", u), dtype=float)
    n_early = np.ascontiguousarray(sig.get("n_early", np.zeros(len(u), np.int64)), dtype=np.int64)
    weight = xscale[list(OE_OUTPUTS)]

    def res(z: np.ndarray) -> np.ndarray:
        x0 = x0_meas + z[n_par:].reshape(nw, 3) * xscale
        sim = simulate_windows(starts, lengths, x0, u, u_early, n_early, z[:n_par] * pscale, A, k, Ps, dt, SUBSTEPS)
        return ((sim[list(OE_OUTPUTS)] - meas) / weight[:, None]).ravel()
    sparsity = _oe_sparsity(lengths, n_par)
    z = np.concatenate([np.ones(n_par), np.zeros(3 * nw)])
    for _ in range(2):
        sol = least_squares(res, z, jac_sparsity=sparsity, method="trf", x_scale="jac", xtol=LSQ_XTOL,
                            ftol=OE_FTOL, max_nfev=OE_MAX_EVALS)
        z = sol.x
        weight = weight * np.sqrt(np.mean(sol.fun.reshape(len(OE_OUTPUTS), -1) ** 2, axis=1))
    r = sol.fun.reshape(len(OE_OUTPUTS), -1)
    bread, scores, hlag = window_terms(sol.jac.tocsr(), sol.fun, lengths, n_par)
    cov = window_cov(bread, scores)
    floor = pscale if size is None else np.maximum(pscale, np.abs(size))
    cov = cov * np.outer(pscale, pscale) + np.diag((LSQ_XTOL * (floor + np.abs(z[:n_par] * pscale))) ** 2)
    units = {"x1": "m", "x2": "m/s", "x3": "Pa"}
    names = [states[i] for i in OE_OUTPUTS]
    scale = weight / np.sqrt(np.mean(r ** 2, axis=1))  # the last pass's weights
    rms = {f"output-error {nm} [{units[nm]}]": float(np.sqrt(np.mean((r[i] * scale[i]) ** 2)))
           for i, nm in enumerate(names)}
    white = {nm: whiteness(r[i], lengths, hlag[i]) for i, nm in enumerate(names)}
    series = {"oe_t": sig["t"][idx]} | {f"oe_res_{nm}": r[i] * scale[i] for i, nm in enumerate(names)}
    return z[:n_par] * pscale, cov, rms, white, series


def window_terms(jac: csr_matrix, res: np.ndarray, lengths: np.ndarray, n_par: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window w of the output-error fit (its rows: each output's samples, in `OE_OUTPUTS`' order), the
    model parameters' Jacobian less its projection on w's three state columns (J~_w): the bread sum
    J~_w' J~_w, the scores g_w = J~_w' r_w (one row per window, in time order), and, per output and lag
    0..`WHITE_LAGS`, the sum of the state projection's entries H_j,j+lag within the windows (what fitting
    the initial states takes out of white noise: `whiteness` expects it)."""
    nw, n = len(lengths), int(lengths.sum())
    n_out = len(res) // n
    offs = np.concatenate([[0], np.cumsum(lengths)])
    bread = np.zeros((n_par, n_par))
    scores = np.zeros((nw, n_par))
    hlag = np.zeros((n_out, WHITE_LAGS + 1))
    for w in range(nw):
        rows = np.concatenate([o * n + np.arange(offs[w], offs[w + 1]) for o in range(n_out)])
        blk = jac[rows].toarray()
        jg, js = blk[:, :n_par], blk[:, n_par + 3 * w: n_par + 3 * w + 3]
        jt = jg - js @ np.linalg.lstsq(js, jg, rcond=None)[0]
        bread += jt.T @ jt
        scores[w] = jt.T @ res[rows]
        q = np.linalg.svd(js, full_matrices=False)[0]  # an orthonormal basis of the state columns
        for o in range(n_out):
            qo = q[o * lengths[w]:(o + 1) * lengths[w]]
            hlag[o, 0] += float(np.sum(qo * qo))
            for lag in range(1, min(WHITE_LAGS, lengths[w] - 1) + 1):
                hlag[o, lag] += float(np.sum(qo[lag:] * qo[:-lag]))
    return bread, scores, hlag


def window_cov(bread: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Covariance of the output-error fit's model parameters, the windows' initial states profiled out
    (`window_terms`). The windows share no sample, so with white sensor noise their scores are
    independent; model error can still carry over from one window to the next, so the meat is the
    Newey-West long-run covariance of the scores in time order (as `hac_cov`). The sandwich B^-1 S B^-1,
    scaled by nw/(nw - n_par)."""
    nw, n_par = scores.shape
    return nw / max(1, nw - n_par) * _sandwich(np.linalg.pinv(bread), scores)


def _sandwich(bread_inv: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """B^-1 S B^-1 with S the Bartlett-weighted long-run covariance of the score rows (bandwidth: `hac_lags`)."""
    g = scores - scores.mean(axis=0)
    lags = hac_lags(g)
    meat = g.T @ g
    for lag in range(1, lags + 1):
        c = g[lag:].T @ g[:-lag]
        meat += (1.0 - lag / (lags + 1.0)) * (c + c.T)
    return bread_inv @ meat @ bread_inv


def whiteness(r: np.ndarray, lengths: np.ndarray, hlag: np.ndarray) -> float:
    """Ljung-Box-type p-value of one output's residuals r (window after window): their autocovariance at
    lags 1..`WHITE_LAGS` within the windows against what white noise leaves after the fit (-s^2 times
    `hlag`, the state projection's lag sums; s^2 = r'r / (n - hlag[0]), the noise variance), each scaled by its
    standard deviation under white noise (s^2 sqrt(pairs)). Sensor noise on the right model gives a
    uniform p; what the model lacks (a valve lag, a structural mode, an offset) correlates the residuals
    from sample to sample and gives p near 0."""
    from scipy.stats import chi2

    win = np.repeat(np.arange(len(lengths)), lengths)
    s2 = float(r @ r) / max(1.0, len(r) - hlag[0])
    if s2 <= 0.0:
        return 1.0
    q = 0.0
    for lag in range(1, len(hlag)):
        same = win[lag:] == win[:-lag]
        pairs = int(np.sum(same))
        if pairs == 0:
            continue
        c = float(r[lag:][same] @ r[:-lag][same])
        q += (c + s2 * hlag[lag]) ** 2 / (s2 * s2 * pairs)
    return float(chi2.sf(q, len(hlag) - 1))


def hac_cov(jac: np.ndarray, res: np.ndarray) -> np.ndarray:
    """Covariance of least-squares estimates whose residuals are correlated in time (not white: model
    error and filtered noise carry over from one period to the next): the sandwich B^-1 S B^-1 with
    B = J'J and S the Newey-West (Bartlett-weighted) long-run covariance of the per-period scores
    g_t = sum over the states of J_t' r_t, its bandwidth by Andrews' AR(1) plug-in rule (`hac_lags`).
    `res`: (states, periods) in time order; the rows of `jac` in the same state-major order."""
    s, n = res.shape
    g = np.einsum("snp,sn->np", jac.reshape(s, n, -1), res)
    return n / max(1, n - jac.shape[1]) * _sandwich(np.linalg.pinv(jac.T @ jac), g)


def hac_lags(g: np.ndarray) -> int:
    """Andrews' (1991) bandwidth for the Bartlett kernel from AR(1) fits to each score series
    (columns of g): 1.1447 (a n)^(1/3), a = sum 4 rho^2 s^4 / ((1-rho)^6 (1+rho)^2) / sum s^4/(1-rho)^4;
    at most half the series."""
    n = len(g)
    x, y = g[:-1], g[1:]
    rho = np.clip(np.sum(x * y, axis=0) / np.maximum(np.sum(x * x, axis=0), 1e-300), -HAC_MAX_RHO, HAC_MAX_RHO)
    s2 = np.mean((y - rho * x) ** 2, axis=0)
    num = np.sum(4.0 * rho**2 * s2**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2))
    den = np.sum(s2**2 / (1.0 - rho) ** 4)
    a = num / den if den > 0 else 0.0
    return int(min(n // 2, math.ceil(1.1447 * (a * n) ** (1.0 / 3.0))))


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

    s = fit_.series
    oe = "oe_t" in s
    fig = Figure(figsize=(8, 9 if oe else 6), dpi=110)
    axes = fig.subplots(4 if oe else 2, 1, sharex=True)
    a1, a2 = axes[0], axes[1]
    a1.plot(s["t"], s["force"], lw=0.8, label="A·x3 (measured, filtered)")
    a1.plot(s["t"], s["force_fit"], lw=0.8, ls="--", label="identified mechanics")
    a1.set_ylabel("Force [N]")
    a1.legend(fontsize=8, loc="upper right")
    a2.plot(s["t"], s["flow"] * 1e-6, lw=0.8, label="x3' (measured, filtered)")
    a2.plot(s["t"], s["flow_fit"] * 1e-6, lw=0.8, ls="--", label="identified pressure equation")
    a2.set_ylabel("x3' [MPa/s]")
    a2.legend(fontsize=8, loc="upper right")
    if oe:  # the output-error fit's residuals, window by window (sensor noise if the model holds)
        for ax, key, f_, unit in ((axes[2], "oe_res_x1", 1e6, "µm"), (axes[3], "oe_res_x3", 1e-3, "kPa")):
            ax.plot(s["oe_t"], s[key] * f_, ".", ms=1.5, label=f"{key[-2:]}: simulated - measured (output error)")
            ax.set_ylabel(f"residual [{unit}]")
            ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("Time [s]")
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
        delay_arg = args.command_delay.strip().lower()
        given = None if delay_arg == "auto" else float(delay_arg)
        if given is not None and not (math.isfinite(given) and given >= 0.0):
            raise ValueError
    except ValueError:
        print(f"eha.sh identify: --command-delay is 'auto' or a delay >= 0 in seconds, not {args.command_delay!r}",
              file=sys.stderr)
        return 2
    try:
        sig, params, dt = signals(bag, window)
        delay, how = (given, "given") if given is not None else recorded_command_delay(bag, params)
        f = fit(sig, params, dt, args.method, delay)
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
    print(f"command delay: {1e3 * f.command_delay:.3f} ms ({how})")
    print("residual RMS: " + ", ".join(f"{k} {v:.4g}" for k, v in f.residual_rms.items()))
    if f.whiteness:
        print("residual whiteness (Ljung-Box p, " + f"{WHITE_LAGS} lags): "
              + ", ".join(f"{k} {v:.2g}" for k, v in f.whiteness.items()))
    if f.structure_limited:
        print(f"warning: the model's structure limits this fit: the output-error residuals are not white "
              f"(p < {WHITE_P:g}): the plant has dynamics the model (7) lacks (a valve lag, a null bias, "
              "a structural mode, sensor offsets, an input delay); the intervals cover the noise, not that bias")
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
    p.add_argument("--method", choices=METHODS, default=METHODS[0],
                   help="output-error (default: the model simulated over short windows, fitted to the measured x1 "
                        "and x3; unbiased by sensor noise) or one-step (each sample predicted from the measured one "
                        "before: faster, biased by sensor noise)")
    p.add_argument("--out", help="the model overlay to write (default: BAG-model.yaml, figure beside it)")
    p.add_argument("--command-delay", default="auto", metavar="auto|S",
                   help="from each sample to the valve's change to the current that answered it [s]; auto "
                        "(default): as the run was configured (0 in lockstep, the CAN bridge's tx_offset, the "
                        "controller's command_delay); a rig's measured delay includes the frames' bus latency")
