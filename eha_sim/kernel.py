"""The plant's integrator compiled with numba: `EHAPlant.advance`'s substeps, ROS-free.

`advance_kernel` does the arithmetic of `eha_sim.plant.advance_python` (the pure-Python reference,
with `eha_control.model.eha.make_rhs`) in the same order: the same four RK4 stages, valve-lag update
and supply-pressure clamp; test_plant.py compares the two. Numba is the simulator's dependency only:
eha_control imports none of this module directly.

The signature is given, so the kernel is compiled (or loaded from the cache in `__pycache__`
beside this file, `cache=True`) when this module is imported, never inside a timed control step.
Plain `fastmath=False` keeps IEEE arithmetic without contraction into FMAs, as CPython evaluates it.
"""
from __future__ import annotations

import math

from numba import njit

_F8 = "float64"
_SIG = (f"UniTuple({_F8}, 4)({_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, int64, "
        f"{_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, boolean, {_F8}, {_F8}, {_F8}, {_F8})")


@njit(inline="always", cache=True)
def _rhs(x1, x2, x3, u, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r):
    """Right-hand side of (7) with (6): `make_rhs`'s f, term for term."""
    if dist_on:
        d = a * (1.0 if x2 > 0.0 else (-1.0 if x2 < 0.0 else 0.0)) + m_L * math.sin(r * x1)
    else:
        d = 0.0
    dp = Ps - (1.0 if u > 0.0 else (-1.0 if u < 0.0 else 0.0)) * x3
    flow = g * math.sqrt(dp if dp > 0.0 else 0.0) * u
    return x2, (-k * x1 - b * x2 + A * x3 - d) / m, -alpha * x2 - beta * x3 + flow


@njit(_SIG, cache=True)
def advance_kernel(x1, x2, x3, i_valve, u, dt, n,
                   m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r, valve_tau):
    """`n` RK4 steps over dt with u held; returns the new (x1, x2, x3, i_valve). Requires n >= 1."""
    h = dt / n
    hh, h6, ps = 0.5 * h, h / 6.0, Ps
    lag = valve_tau > 0.0
    iv = i_valve if lag else u
    a_lag = 1.0 - math.exp(-h / valve_tau) if lag else 1.0
    for _ in range(n):
        if lag:
            iv += a_lag * (u - iv)
        a1, a2, a3 = _rhs(x1, x2, x3, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r)
        b1, b2, b3 = _rhs(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, iv,
                          m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r)
        c1, c2, c3 = _rhs(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, iv,
                          m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r)
        d1, d2, d3 = _rhs(x1 + h * c1, x2 + h * c2, x3 + h * c3, iv,
                          m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r)
        x1 += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x2 += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x3 += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        # Supply-pressure limit: the load pressure cannot exceed the supply.
        if x3 > ps:
            x3 = ps
        elif x3 < -ps:
            x3 = -ps
    return x1, x2, x3, iv
