"""Sampled-data design of the tracking loop, ROS-free: the linearized closed loop of one control period
and gains derived from the model.

The closed loop about rest (zero reference, no disturbance) is linear: the plant (7) with its flow
term g*sqrt(Ps)*u, held over the period (exact zero-order hold, `zoh`), and the controller and the
DOB as the code runs them (their one-period maps by finite differences of `TrackingController.step`
and `DisturbanceObserver.update`, so the matrix is what the code does, not a transcription of it).

`design_gains` chooses the damping gains Kd3, Kd2 of the law for a model and a loop rate: those whose
worst disturbance-step response over a set of plants around the model (the hydraulic mode
sqrt(alpha*A/m), which a 1 kHz loop sees aliased, anywhere in a band) is smallest.
`controller_gains` is how every user of the controller (node, offline loop, re-run) gets its gains.
Theory and measurements: docs/design.md "Gains that follow the model".
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from eha_control.control.controller import Gains, TrackingController
from eha_control.control.observer import DisturbanceObserver
from eha_control.model.eha import EHAParams

# Finite-difference steps per closed-loop state: x1 [m], x2 [m/s], x3 [Pa], e0 [m s],
# d_hat_prev [N], x2_hat [m/s], integ [m], e3_lp [Pa], e2_lp [m/s], e3_hp_prev [Pa], u_prev [mA]. The
# maps are linear in them but for the VSC's tanh and the square root, whose curvature these steps keep
# below 1e-9 relative.
_DELTA = (1e-9, 1e-7, 1.0, 1e-12, 1e-6, 1e-7, 1e-10, 1.0, 1e-7, 1.0, 1e-6)
STATE_NAMES = ("x1", "x2", "x3", "e0", "d_hat_prev", "x2_hat", "integ", "e3_lp", "e2_lp", "e3_hp_prev", "u_prev")


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small dense matrices)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    x = a / (2.0**s)
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 20):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def zoh(model: EHAParams, dt: float, theta: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of (7) linearized about rest:
    x_{k+1} = Phi x_k + Gam u_k + Gam_d d_k.

    x = (x1, x2, x3); u [mA]; d a disturbance force [N] held over the period; theta scales the flow
    gain (a plant whose valve delivers theta times the model's flow)."""
    p = model
    a = np.array([[0.0, 1.0, 0.0],
                  [-p.k / p.m, -p.b / p.m, p.A / p.m],
                  [0.0, -p.alpha, -p.beta]])
    b = np.array([0.0, 0.0, theta * p.g * math.sqrt(p.Ps)])
    bd = np.array([0.0, -1.0 / p.m, 0.0])
    aug = np.zeros((5, 5))
    aug[:3, :3], aug[:3, 3], aug[:3, 4] = a * dt, b * dt, bd * dt
    e = expm(aug)
    return e[:3, :3], e[:3, 3], e[:3, 4]


def zoh_delayed(model: EHAParams, dt: float, delay: float, theta: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hold with the command reaching the valve `delay` after the sample (0 <= delay < dt):
    x_{k+1} = Phi x_k + Gam0 u_k + Gam1 u_{k-1} + Gam_d d_k (u_{k-1} still acts over [0, delay])."""
    if not 0.0 <= delay < dt:
        raise ValueError(f"command delay {delay:g} s must lie in [0, {dt:g}) s (one period)")
    phi, _, gd = zoh(model, dt, theta)
    e_late, gam_late, _ = zoh(model, dt - delay, theta)
    if delay == 0.0:
        return phi, gam_late, np.zeros(3), gd
    _, gam_early, _ = zoh(model, delay, theta)
    return phi, gam_late, e_late @ gam_early, gd


def loop_matrix(model: EHAParams, gains: Gains, KP: float, KI: float, dt: float, theta: float = 1.0,
                theta_hat: float = 1.0, plant: EHAParams | None = None, delay: float = 0.0) -> np.ndarray:
    """The sampled closed loop z_k -> z_{k+1} about rest, z as STATE_NAMES (DOB in the loop).

    `plant` (default: the model) is the truth held by the zero-order hold, theta its flow-gain factor,
    theta_hat the controller's flow-gain estimate (held fixed: the adaptation is not linearized),
    `delay` the time from a sample to its current reaching the valve [s]."""
    phi, gam, gam1, _ = zoh_delayed(plant or model, dt, delay, theta)
    ref = (0.0, 0.0, 0.0, 0.0)

    def one_period(z: np.ndarray) -> np.ndarray:
        x1, x2, x3, e0, dprev, x2h, integ, e3lp, e2lp, e3hp, u_prev = (float(v) for v in z)
        dob = DisturbanceObserver(model, KP, KI, x2_hat=x2h, integ=integ)
        d_hat = dob.update(x1, x2, x3, dt)
        ctl = TrackingController(model, gains, dt)
        ctl.e0, ctl.d_hat_prev, ctl.e3_lp, ctl.e2_lp, ctl.flow.theta_hat = e0, dprev, e3lp, e2lp, theta_hat
        ctl.e3_hp_prev = e3hp
        u = ctl.step(ref, x1, x2, x3, d_hat, adapt=False)
        x_next = phi @ np.array([x1, x2, x3]) + gam * u + gam1 * u_prev
        return np.array([*x_next, ctl.e0, ctl.d_hat_prev, dob.x2_hat, dob.integ, ctl.e3_lp, ctl.e2_lp,
                         ctl.e3_hp_prev, u])

    n = len(_DELTA)
    jac = np.zeros((n, n))
    for j, h in enumerate(_DELTA):
        dz = np.zeros(n)
        dz[j] = h
        jac[:, j] = (one_period(dz) - one_period(-dz)) / (2.0 * h)
    return jac


def poles(jac: np.ndarray, dt: float) -> np.ndarray:
    """Continuous-equivalent poles log(z)/dt [1/s] of the sampled loop's eigenvalues z, slowest first."""
    with np.errstate(divide="ignore", invalid="ignore"):  # z = 0 (a state the loop forgets): -inf
        s = np.log(np.linalg.eigvals(jac).astype(complex)) / dt
    return s[np.argsort(np.abs(s))]


def step_energies(jacs: np.ndarray, bd: np.ndarray) -> np.ndarray:
    """sum_k x1_k^2 [m^2] of each loop's response to a unit step of disturbance force (1 N from k = 0),
    for a stack of loop matrices: disturbance rejection and the hydraulic mode's ringing in one figure;
    inf where the loop is unstable.

    With z_ss the steady state (x1_ss = 0: the DOB integrates the disturbance away), x1_k = c J^k
    (z_0 - z_ss) and the sum is the discrete Lyapunov form z_ss' P z_ss, P = J' P J + c c'."""
    n_set, n = jacs.shape[0], jacs.shape[1]
    out = np.full(n_set, math.inf)
    radius = np.max(np.abs(np.linalg.eigvals(jacs)), axis=1)
    ok = np.flatnonzero(radius < 1.0)
    if ok.size == 0:
        return out
    j = jacs[ok]
    eye = np.eye(n)
    z_ss = np.linalg.solve(eye - j, np.broadcast_to(bd, (ok.size, n))[..., None])[..., 0]
    jt = np.transpose(j, (0, 2, 1))
    kron = np.einsum("aij,akl->aikjl", jt, jt).reshape(ok.size, n * n, n * n)
    cc = np.zeros(n * n)
    cc[0] = 1.0  # vec(c c'), c = e_x1
    p = np.linalg.solve(np.eye(n * n) - kron, np.broadcast_to(cc, (ok.size, n * n))[..., None])[..., 0]
    p = p.reshape(ok.size, n, n)
    e = np.einsum("ai,aij,aj->a", z_ss, p, z_ss)
    out[ok] = np.where(np.abs(z_ss[:, 0]) < 1e-12, e, math.inf)  # a lasting x1 offset: the sum diverges
    return out


@dataclass(frozen=True)
class Design:
    """The result of `design_gains`: the gains, the objective per plant and the model loop's poles."""

    gains: Gains
    plants: tuple[tuple[float, float], ...]  # the plant set: (mass factor, theta_hat) per plant
    energy: tuple[float, ...]  # step energy per plant of the set [m^2]
    poles: tuple[complex, ...]  # continuous-equivalent poles of the loop with the model as plant [1/s]
    radius: float  # its spectral radius


KD3_GRID = tuple(sorted({0.0, *(s * v for v in (50, 100, 200, 300, 450, 600, 800, 1000, 1500, 2000, 3000)
                                  for s in (-1.0, 1.0))}))  # [1/s]
KD2_GRID = tuple(sorted({0.0, *(s * v for v in (0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5)
                                  for s in (-1.0, 1.0))}))  # [-]
BANDS = (2.0, 1.6, 1.25, 1.0)  # plant-mass bands tried, widest first: the mass anywhere in [m/band, m*band]
# A mode at a multiple of the sampling frequency is invisible at the samples: no sampled feedback damps
# it. Plants whose hydraulic mode lies within this fraction of k*rate (k >= 1) are left out of the set.
ALIAS_GUARD = 0.15


def mass_set(model: EHAParams, dt: float, band: float, points: int = 9,
             guard: float = ALIAS_GUARD) -> tuple[float, ...]:
    """Mass factors spread geometrically over [1/band, band], the model (1.0) always included, without
    the plants whose hydraulic mode sits within `guard` of a multiple of the sampling frequency."""
    out = [1.0]
    for f in (np.geomspace(1.0 / band, band, points) if band > 1.0 else ()):
        r = model.omega_h / math.sqrt(float(f)) * dt / (2.0 * math.pi)  # mode frequency / sampling frequency
        k = round(r)
        if k >= 1 and abs(r - k) < guard:
            continue
        out.append(float(f))
    return tuple(sorted(set(out)))


@functools.lru_cache(maxsize=64)
def design_gains(model: EHAParams, base: Gains, KP: float, KI: float, dt: float,
                 kd3_grid: tuple[float, ...] = KD3_GRID, kd2_grid: tuple[float, ...] = KD2_GRID,
                 bands: tuple[float, ...] = BANDS, delay: float = 0.0) -> Design:
    """Kd3, Kd2 for the model: the pair of the grids with the smallest worst step energy over a plant
    set, the other gains as in `base`. The set: the model with theta_hat anywhere within the bounds of
    `base` (the adaptation frozen at a bound, or a valve off by that factor), and the model with its
    mass on the widest band of `bands` for which some pair keeps every plant stable (`mass_set`). The
    loop is linear in Kd3 and Kd2: three Jacobians per plant serve the whole grid. ValueError when
    not even the model and the theta bounds can be stabilized."""
    jacs: dict[tuple[float, float], tuple[np.ndarray, ...]] = {}

    def energies(f: float, th: float, k3: np.ndarray, k2: np.ndarray) -> np.ndarray:
        if (f, th) not in jacs:
            pl = replace(model, m=model.m * f)

            def jac(kd3: float, kd2: float) -> np.ndarray:
                return loop_matrix(model, base.with_(Kd3=kd3, Kd2=kd2), KP, KI, dt, plant=pl, theta_hat=th,
                                   delay=delay)
            j00 = jac(0.0, 0.0)
            bd = np.zeros(j00.shape[0])
            bd[:3] = zoh(pl, dt)[2]
            jacs[(f, th)] = (j00, jac(1.0, 0.0) - j00, jac(0.0, 1.0) - j00, bd)
        j00, d3, d2, bd = jacs[(f, th)]
        return step_energies(j00 + k3[:, None, None] * d3 + k2[:, None, None] * d2, bd)

    def search(plants: tuple[tuple[float, float], ...], g3: list[float], g2: list[float]) -> tuple[int, float, float]:
        k3, k2 = np.repeat(np.asarray(g3), len(g2)), np.tile(np.asarray(g2), len(g3))
        worst = np.max(np.stack([energies(f, th, k3, k2) for f, th in plants]), axis=0)
        i = int(np.argmin(worst))
        return (i, float(k3[i]), float(k2[i])) if math.isfinite(worst[i]) else (-1, 0.0, 0.0)

    thetas = theta_set(base.theta_min, base.theta_max)
    f3, f2 = sorted(kd3_grid), sorted(kd2_grid)
    c3, c2 = f3[::COARSE_STRIDE], f2[::COARSE_STRIDE]  # coarse pass, then the fine grid around its best
    for band in bands:
        plants = tuple((1.0, th) for th in thetas) + tuple((f, 1.0) for f in mass_set(model, dt, band) if f != 1.0)
        i, b3, b2 = search(plants, c3, c2)
        if i < 0:
            continue
        near3 = [v for v in f3 if _neighbours(c3, b3)[0] <= v <= _neighbours(c3, b3)[1]]
        near2 = [v for v in f2 if _neighbours(c2, b2)[0] <= v <= _neighbours(c2, b2)[1]]
        _, b3, b2 = search(plants, near3, near2)  # contains the coarse best: never worse
        gains = base.with_(Kd3=b3, Kd2=b2)
        per = [float(energies(f, th, np.array([b3]), np.array([b2]))[0]) for f, th in plants]
        jac = loop_matrix(model, gains, KP, KI, dt, delay=delay)
        return Design(gains, plants, tuple(per), tuple(poles(jac, dt)), float(np.max(np.abs(np.linalg.eigvals(jac)))))
    raise ValueError(f"no damping gains Kd3, Kd2 keep the sampled loop stable for the model itself with "
                     f"theta_hat in [{base.theta_min:g}, {base.theta_max:g}] "
                     f"(hydraulic mode {model.omega_h / (2 * math.pi):.0f} Hz at {1 / dt:.0f} Hz)")


COARSE_STRIDE = 3  # the coarse pass takes every third grid value


def _neighbours(grid: list[float], v: float) -> tuple[float, float]:
    """The grid values on either side of v (v itself at an end)."""
    i = grid.index(v)
    return grid[max(0, i - 1)], grid[min(len(grid) - 1, i + 1)]


def theta_set(lo: float, hi: float, points: int = 5) -> tuple[float, ...]:
    """theta_hat values over [lo, hi] (1.0 included): the adaptation's range."""
    return tuple(sorted({1.0, *(float(v) for v in np.geomspace(lo, hi, points))}))


SLOW_POLE = 1.0  # [1/s] poles slower than this are the loop's integrators (e0, the DOB), not a mode of it
# Flow-gain factors theta/theta_hat scanned for the stable range: geometric, x0.05 to x8 [-]
FLOW_GAIN_SCAN = tuple(float(v) for v in np.geomspace(0.05, 8.0, 41))
FLOW_GAIN_RTOL = 1e-3  # the range's upper edge is bisected to this relative width [-]


def least_damped_pole(s: tuple[complex, ...] | np.ndarray, floor: float = SLOW_POLE) -> complex:
    """Of continuous-equivalent poles `s` [1/s] (as `poles` gives them), the slowest-decaying one faster
    than `floor`: the loop's least-damped mode (docs/performance.md "Plant = model")."""
    fast = [complex(v) for v in s if abs(v) > floor]
    return max(fast, key=lambda v: v.real) if fast else complex("nan")


def flow_gain_range(model: EHAParams, gains: Gains, KP: float, KI: float, dt: float, delay: float = 0.0,
                    factors: tuple[float, ...] = FLOW_GAIN_SCAN, rtol: float = FLOW_GAIN_RTOL
                    ) -> tuple[float, float, bool]:
    """The flow-gain factors for which the sampled loop is stable: a plant whose valve delivers theta
    times the flow the controller assumes (theta_hat = 1), theta over `factors`. Returns the smallest and
    the largest stable factor (that one bisected towards the next, unstable factor to `rtol`) and whether
    the stable factors of the scan are one contiguous run; (nan, nan, False) if none is stable."""
    def stable(theta: float) -> bool:
        jac = loop_matrix(model, gains, KP, KI, dt, theta=theta, delay=delay)
        return float(np.max(np.abs(np.linalg.eigvals(jac)))) < 1.0

    ok = [stable(f) for f in factors]
    idx = [i for i, v in enumerate(ok) if v]
    if not idx:
        return math.nan, math.nan, False
    lo, hi = idx[0], idx[-1]
    edge = factors[hi]
    if hi + 1 < len(factors):
        a, b = edge, factors[hi + 1]
        while b / a > 1.0 + rtol:
            mid = math.sqrt(a * b)
            a, b = (mid, b) if stable(mid) else (a, mid)
        edge = a
    return factors[lo], edge, hi - lo + 1 == len(idx)


def controller_gains(p: dict[str, Any], dt: float) -> tuple[EHAParams, Gains, Design | None]:
    """The controller's model and gains from its parameters (controller_node's section): with
    derive_damping, Kd3 and Kd2 come from `design_gains` for this model and its command delay, else as
    given (and always for the PI baseline, which has no damping terms)."""
    model = EHAParams.from_dict({**p, "disturbance_enabled": False})
    gains = Gains.from_dict(p)
    if not bool(p["derive_damping"]) or gains.law == "pi":
        return model, gains, None
    d = design_gains(model, gains.with_(Kd3=0.0, Kd2=0.0), float(p["KP"]), float(p["KI"]), dt,
                     delay=command_delay(p))
    return model, d.gains, d


def command_delay(p: dict[str, Any]) -> float:
    """Sample to valve [s] the design assumes: 0 in lockstep (the plant applies each command at its
    sample instant, as the offline loop does), else the controller's `command_delay`."""
    return 0.0 if bool(p.get("lockstep", True)) else float(p["command_delay"])
