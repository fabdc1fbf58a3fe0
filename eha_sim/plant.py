"""The simulated EHA: model (7) with the disturbance (6) integrated with fixed-step RK4, and its sensors.

State x = (x1, x2, x3): piston position [m], velocity [m/s], load pressure [Pa].
Input u: servo-valve current [mA], held constant over a control period (zero-order hold).
The hydraulic mode sqrt(alpha*A/m) ~ 5.7e3 rad/s is nearly undamped, so the plant takes
`substeps` RK4 steps per period; test_plant.py measures that choice against a fine reference.
`advance` runs the numba kernel of eha_sim.kernel; `advance_python` the same source in plain Python, the
reference test_plant.py compares the kernel with.
"""
from __future__ import annotations

import operator
import random
from dataclasses import dataclass, field
from typing import Any

from eha_control.model.eha import EHAParams, rhs_params
from eha_sim.kernel import Advance, advance_kernel, advance_python


def kernel_params(p: EHAParams) -> tuple[float | bool, ...]:
    """The parameters `advance_kernel` takes after (x1, x2, x3, i_valve, u, dt, n), in its order."""
    return (*rhs_params(p), float(p.valve_tau))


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
        self._kernel_of: tuple[EHAParams, tuple[float | bool, ...]] | None = None

    @property
    def state(self) -> tuple[float, float, float]:
        return self.x1, self.x2, self.x3

    def reset(self, x1: float = 0.0, x2: float = 0.0, x3: float = 0.0) -> None:
        self.x1, self.x2, self.x3, self.i_valve, self.t = x1, x2, x3, 0.0, 0.0

    def advance(self, u: float, dt: float, substeps: int | None = None) -> None:
        """Integrate (7) over dt with u held (ZOH), `substeps` RK4 steps (default: the plant's): the numba kernel."""
        self._advance(advance_kernel, u, dt, substeps)

    def advance_python(self, u: float, dt: float, substeps: int | None = None) -> None:
        """`advance` with the same integrator in plain Python: the reference the kernel is tested against."""
        self._advance(advance_python, u, dt, substeps)

    def _advance(self, integrate: Advance, u: float, dt: float, substeps: int | None) -> None:
        p = self.p
        if self._kernel_of is None or self._kernel_of[0] is not p:  # p may be replaced (plant_node's live parameters)
            self._kernel_of = (p, kernel_params(p))
        n = self.substeps if substeps is None else operator.index(substeps)  # a float is a TypeError, as in range()
        self.x1, self.x2, self.x3, self.i_valve = integrate(
            self.x1, self.x2, self.x3, self.i_valve, float(u), float(dt), n, *self._kernel_of[1])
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
