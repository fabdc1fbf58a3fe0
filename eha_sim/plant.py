"""The simulated EHA: model (7) with the disturbance (6) integrated with fixed-step RK4, and its sensors.

State x = (x1, x2, x3): piston position [m], velocity [m/s], load pressure [Pa].
Input u: servo-valve current [mA], held constant over a control period (zero-order hold).
The hydraulic mode sqrt(alpha*A/m) ~ 5.7e3 rad/s is nearly undamped, so the plant takes
`substeps` RK4 steps per period; test_plant.py measures that choice against a fine reference.
`advance` runs the numba kernel of eha_sim.kernel; `advance_python` is the same integration in plain
Python (with eha_control.model.eha.make_rhs), the reference test_plant.py compares the kernel with.
"""
from __future__ import annotations

import math
import operator
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from eha_control.model.eha import EHAParams, make_rhs
from eha_sim.kernel import advance_kernel


def kernel_params(p: EHAParams) -> tuple[float | bool, ...]:
    """The parameters `advance_kernel` takes after (x1, x2, x3, i_valve, u, dt, n), in its order."""
    return (float(p.m), float(p.A), float(p.k), float(p.b), float(p.Ps), float(p.alpha), float(p.beta),
            float(p.g), bool(p.disturbance_enabled), float(p.dist_a), float(p.dist_m_L), float(p.dist_r),
            float(p.valve_tau))


@dataclass
class EHAPlant:
    """Explicit-state plant: call `advance(u, dt)` once per control period."""

    p: EHAParams
    substeps: int
    x1: float = 0.0
    x2: float = 0.0
    x3: float = 0.0
    i_valve: float = 0.0  # effective valve current after the optional lag [mA]
    t: float = 0.0

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        self._rhs_of: tuple[EHAParams, Callable[..., tuple[float, float, float]]] | None = None
        self._kernel_of: tuple[EHAParams, tuple[float | bool, ...]] | None = None

    @property
    def state(self) -> tuple[float, float, float]:
        return self.x1, self.x2, self.x3

    def reset(self, x1: float = 0.0, x2: float = 0.0, x3: float = 0.0) -> None:
        self.x1, self.x2, self.x3, self.i_valve, self.t = x1, x2, x3, 0.0, 0.0

    def advance(self, u: float, dt: float, substeps: int | None = None) -> None:
        """Integrate (7) over dt with u held (ZOH), `substeps` RK4 steps (default: the plant's).

        The numba kernel: `advance_python`'s arithmetic in the same order (test_plant.py compares them).
        """
        p = self.p
        if self._kernel_of is None or self._kernel_of[0] is not p:  # p may be replaced (plant_node's live parameters)
            self._kernel_of = (p, kernel_params(p))
        n = self.substeps if substeps is None else operator.index(substeps)  # a float is a TypeError, as in range()
        self.x1, self.x2, self.x3, self.i_valve = advance_kernel(
            self.x1, self.x2, self.x3, self.i_valve, float(u), float(dt), n, *self._kernel_of[1])
        self.t += dt

    def advance_python(self, u: float, dt: float, substeps: int | None = None) -> None:
        """`advance` in plain Python with `make_rhs`: the reference the numba kernel is tested against."""
        p = self.p
        if self._rhs_of is None or self._rhs_of[0] is not p:  # p may be replaced (plant_node's live parameters)
            self._rhs_of = (p, make_rhs(p))
        f = self._rhs_of[1]
        n = self.substeps if substeps is None else substeps
        h = dt / n
        hh, h6, ps = 0.5 * h, h / 6.0, p.Ps
        x1, x2, x3 = self.x1, self.x2, self.x3
        lag = p.valve_tau > 0.0
        iv = self.i_valve if lag else u
        a_lag = 1.0 - math.exp(-h / p.valve_tau) if lag else 1.0
        for _ in range(n):
            if lag:
                iv += a_lag * (u - iv)
            a1, a2, a3 = f(x1, x2, x3, iv)
            b1, b2, b3 = f(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, iv)
            c1, c2, c3 = f(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, iv)
            d1, d2, d3 = f(x1 + h * c1, x2 + h * c2, x3 + h * c3, iv)
            x1 += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            x2 += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
            x3 += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
            # Supply-pressure limit: the load pressure cannot exceed the supply.
            if x3 > ps:
                x3 = ps
            elif x3 < -ps:
                x3 = -ps
        self.x1, self.x2, self.x3, self.i_valve = x1, x2, x3, iv
        self.t += dt


@dataclass
class SensorModel:
    """Optional sensor noise and quantization (off when all zero)."""

    noise_x1: float = 0.0
    noise_x2: float = 0.0
    noise_x3: float = 0.0
    quant_x1: float = 0.0
    quant_x3: float = 0.0
    seed: int = 1
    _rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> SensorModel:
        return cls(
            float(p.get("noise_x1", 0.0)), float(p.get("noise_x2", 0.0)), float(p.get("noise_x3", 0.0)),
            float(p.get("quant_x1", 0.0)), float(p.get("quant_x3", 0.0)), int(p.get("noise_seed", 1)),
        )

    def measure(self, x1: float, x2: float, x3: float) -> tuple[float, float, float]:
        g = self._rng.gauss
        if self.noise_x1:
            x1 += g(0.0, self.noise_x1)
        if self.noise_x2:
            x2 += g(0.0, self.noise_x2)
        if self.noise_x3:
            x3 += g(0.0, self.noise_x3)
        if self.quant_x1:
            x1 = round(x1 / self.quant_x1) * self.quant_x1
        if self.quant_x3:
            x3 = round(x3 / self.quant_x3) * self.quant_x3
        return x1, x2, x3
