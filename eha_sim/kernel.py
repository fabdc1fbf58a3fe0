"""The plant's integrator, written once: the same code compiled with numba (`advance_kernel`) and run in
plain Python (`advance_python`), ROS-free.

`_advance` is the fixed-step RK4 loop over `substeps` with u held (zero-order hold), the optional
first-order valve lag and the supply-pressure clamp, around the rig plant's right-hand side `_rig_rhs`.
That is the model's own `eha_control.model.eha.rhs` (`_f`: (7) with (6), for the valve opening and the
piston's mass) plus the rig effects eha_sim adds, each off unless configured (docs/design.md "Rig
effects"): second-order spool dynamics with a stroke limit, a null bias, the load's zero offset, static
(Stribeck) friction and a structural mode (a load mass on a spring and damper behind the piston). With
every effect off the extra force is 0.0 and the extra states stand still, so the result is bit-identical to
RK4 on `rhs` alone (test_plant.py). For the kernel both functions are compiled by numba
(`inline="always"`); for the Python reference they are the same bytecode with the plain `rhs`.
`EHAPlant.advance` runs the kernel (per-period cost: docs/performance.md "Plant integrator").
test_plant.py asserts the two bit-identical: `fastmath=False` keeps IEEE arithmetic without contraction
into FMAs, as CPython evaluates it. Numba is the simulator's dependency only: eha_control imports none of
this module.

The signature is given, so the kernel is compiled (or loaded from the cache in `__pycache__` beside
this file) when this module is imported, never inside a timed control step.
"""
from __future__ import annotations

import math
import types
from collections.abc import Callable

from numba import njit

from eha_control.model.eha import rhs

_F8 = "float64"
_SIG = (f"UniTuple({_F8}, 8)({', '.join([_F8] * 10)}, int64, {', '.join([_F8] * 8)}, boolean, "
        f"{', '.join([_F8] * 14)})")

Advance = Callable[..., tuple[float, float, float, float, float, float, float, float]]


def _rig_rhs(x1, x2, x3, xv, vv, y, vy, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r,
             omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s):
    """Derivatives of (x1, x2, x3, xv, vv, y, vy) for the valve current iv [mA] (after the optional lag).

    xv, vv: spool position as the current that holds it [mA] and its rate [mA/s] (used if omega_v > 0);
    y, vy: the load mass's position [m] and velocity [m/s] (used if k_s > 0). The valve opening is the spool
    (or iv) limited to +-i_stroke (if > 0) less the null bias i_null; the model's rhs gives (7) for it and the
    piston's mass (m less the structure's m_s), with (6) unless the rig's friction (Stribeck) or load (at
    x1 - x0) replace it; those and the structure's spring and damper are the extra force F on the piston."""
    spool = omega_v > 0.0
    struct = k_s > 0.0
    s = xv if spool else iv
    if i_stroke > 0.0:
        s = min(max(s, -i_stroke), i_stroke)
    m_p = m - m_s if struct else m  # the piston's share of m [kg]
    stribeck = a_s > a and v_s > 0.0
    own_d = dist_on and (stribeck or x0 != 0.0)  # the rig's friction and load in place of (6)
    d1, d2, d3 = _f(x1, x2, x3, s - i_null, m_p, A, k, b, Ps, alpha, beta, g, dist_on and not own_d, a, m_L, r)
    F = 0.0
    if own_d:
        f = a
        if stribeck:
            q = x2 / v_s
            f += (a_s - a) * math.exp(-q * q)
        F = f * (1.0 if x2 > 0.0 else (-1.0 if x2 < 0.0 else 0.0)) + m_L * math.sin(r * (x1 - x0))
    dvx, dvv, dvy = 0.0, 0.0, 0.0
    if struct:
        fs = k_s * (x1 - y) + c_s * (x2 - vy)  # the structure's spring and damper on the piston [N]
        F += fs
        dvy = fs / m_s
    if spool:
        dvx = vv
        dvv = omega_v * (omega_v * (iv - xv) - 2.0 * zeta_v * vv)
    return d1, d2 - F / m_p, d3, dvx, dvv, vy if struct else 0.0, dvy


def _advance(x1, x2, x3, i_valve, xv, vv, y, vy, u, dt, n, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r,
             valve_tau, omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s):
    """`n` RK4 steps over dt with u held -> (x1, x2, x3, i_valve, xv, vv, y, vy); after n the parameters of
    `rhs`, valve_tau, then the rig effects' of `_rig_rhs`. Requires n >= 1."""
    h = dt / n
    hh, h6 = 0.5 * h, h / 6.0
    lag = valve_tau > 0.0
    spool = omega_v > 0.0
    struct = k_s > 0.0
    iv = i_valve if lag else u
    a_lag = 1.0 - math.exp(-h / valve_tau) if lag else 1.0
    for _ in range(n):
        if lag:
            iv += a_lag * (u - iv)
        a1, a2, a3, a4, a5, a6, a7 = _g(x1, x2, x3, xv, vv, y, vy, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a,
                                        m_L, r, omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s)
        b1, b2, b3, b4, b5, b6, b7 = _g(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, xv + hh * a4, vv + hh * a5,
                                        y + hh * a6, vy + hh * a7, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a,
                                        m_L, r, omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s)
        c1, c2, c3, c4, c5, c6, c7 = _g(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, xv + hh * b4, vv + hh * b5,
                                        y + hh * b6, vy + hh * b7, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a,
                                        m_L, r, omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s)
        d1, d2, d3, d4, d5, d6, d7 = _g(x1 + h * c1, x2 + h * c2, x3 + h * c3, xv + h * c4, vv + h * c5,
                                        y + h * c6, vy + h * c7, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a,
                                        m_L, r, omega_v, zeta_v, i_stroke, i_null, x0, a_s, v_s, m_s, k_s, c_s)
        x1 += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x2 += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x3 += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        if spool:
            xv += h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
            vv += h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5)
            # The spool's end stops: it rests there until the current pulls it back.
            if i_stroke > 0.0 and abs(xv) > i_stroke:
                xv = math.copysign(i_stroke, xv)
                if vv * xv > 0.0:
                    vv = 0.0
        if struct:
            y += h6 * (a6 + 2.0 * b6 + 2.0 * c6 + d6)
            vy += h6 * (a7 + 2.0 * b7 + 2.0 * c7 + d7)
        # Supply-pressure limit: the load pressure cannot exceed the supply.
        if x3 > Ps:
            x3 = Ps
        elif x3 < -Ps:
            x3 = -Ps
    return x1, x2, x3, iv, xv, vv, y, vy


_f = njit(inline="always")(rhs)  # the model's right-hand side `_rig_rhs` calls (compiled; Python below)
_g = njit(inline="always")(_rig_rhs)  # the rig plant's right-hand side `_advance` calls (compiled)
advance_kernel: Advance = njit(_SIG, cache=True)(_advance)
rig_rhs_python = types.FunctionType(_rig_rhs.__code__, {**globals(), "_f": rhs}, "rig_rhs_python")
advance_python: Advance = types.FunctionType(_advance.__code__, {**globals(), "_g": rig_rhs_python},
                                             "advance_python")
