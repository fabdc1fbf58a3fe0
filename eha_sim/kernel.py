"""The plant's integrator, written once: the same code compiled with numba (`advance_kernel`) and run in
plain Python (`advance_python`), ROS-free.

`_advance` is the fixed-step RK4 loop over `substeps` with u held (zero-order hold), the optional
first-order valve lag and the supply-pressure clamp, around the right-hand side `_f`: the model's own
`eha_control.model.eha.rhs`, compiled by numba (`inline="always"`) for the kernel, and that function
itself for the Python reference (the same bytecode with `_f` bound to it). `EHAPlant.advance` runs the
kernel: 40-67 us per 1 ms period in Python, 2.5-4 us compiled (measured). test_plant.py asserts the two
bit-identical: `fastmath=False` keeps IEEE arithmetic without contraction into FMAs, as CPython evaluates
it. Numba is the simulator's dependency only: eha_control imports none of this module.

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
_SIG = (f"UniTuple({_F8}, 4)({_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, int64, "
        f"{_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, boolean, {_F8}, {_F8}, {_F8}, {_F8})")

Advance = Callable[..., tuple[float, float, float, float]]

_f = njit(inline="always")(rhs)  # the right-hand side `_advance` calls (compiled; Python below)


def _advance(x1, x2, x3, i_valve, u, dt, n, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r, valve_tau):
    """`n` RK4 steps over dt with u held -> (x1, x2, x3, i_valve); after n the parameters of `rhs`, then
    valve_tau. Requires n >= 1."""
    h = dt / n
    hh, h6 = 0.5 * h, h / 6.0
    lag = valve_tau > 0.0
    iv = i_valve if lag else u
    a_lag = 1.0 - math.exp(-h / valve_tau) if lag else 1.0
    for _ in range(n):
        if lag:
            iv += a_lag * (u - iv)
        a1, a2, a3 = _f(x1, x2, x3, iv, m, A, k, b, Ps, alpha, beta, g, dist_on, a, m_L, r)
        b1, b2, b3 = _f(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, iv, m, A, k, b, Ps, alpha, beta, g, dist_on,
                        a, m_L, r)
        c1, c2, c3 = _f(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, iv, m, A, k, b, Ps, alpha, beta, g, dist_on,
                        a, m_L, r)
        d1, d2, d3 = _f(x1 + h * c1, x2 + h * c2, x3 + h * c3, iv, m, A, k, b, Ps, alpha, beta, g, dist_on,
                        a, m_L, r)
        x1 += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x2 += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x3 += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        # Supply-pressure limit: the load pressure cannot exceed the supply.
        if x3 > Ps:
            x3 = Ps
        elif x3 < -Ps:
            x3 = -Ps
    return x1, x2, x3, iv


advance_kernel: Advance = njit(_SIG, cache=True)(_advance)
advance_python: Advance = types.FunctionType(_advance.__code__, {**globals(), "_f": rhs}, "advance_python")
