"""The simulated EHA: model (7) with the disturbance (6) integrated with fixed-step RK4, the rig effects
eha_sim adds to it, and its sensors.

State x = (x1, x2, x3): piston position [m], velocity [m/s], load pressure [Pa]; with the rig effects
also the spool (xv [mA], vv [mA/s]) and the load mass behind the structure's spring (y [m], vy [m/s]).
Input u: servo-valve current [mA], held constant over a control period (zero-order hold).
The hydraulic mode sqrt(alpha*A/m) ~ 5.7e3 rad/s is nearly undamped, so the plant takes
`substeps` RK4 steps per period; test_plant.py measures that choice against a fine reference.
`advance` runs the numba kernel of eha_sim.kernel; `advance_python` the same source in plain Python, the
reference test_plant.py compares the kernel with. `RigEffects` (all off by default) are the plant's only:
the DOB and the controller keep the model (7).
"""
from __future__ import annotations

import dataclasses
import math
import operator
import random
from dataclasses import dataclass, field
from typing import Any

from eha_control.model.eha import EHAParams, disturbance, rhs_params
from eha_control.param_specs import rig_inconsistency
from eha_sim.kernel import Advance, advance_kernel, advance_python, rig_rhs_python


@dataclass(frozen=True)
class RigEffects:
    """What a rig adds to (7) and (6), each off at its default (docs/design.md "Rig effects")."""

    valve_omega: float = 0.0  # spool natural frequency omega_v [rad/s]; 0 = the spool follows the current
    valve_zeta: float = 0.0  # spool damping ratio zeta_v [-]
    valve_stroke: float = 0.0  # full spool stroke as the current that reaches it [mA]; 0 = unlimited
    valve_null: float = 0.0  # null bias: the current of zero flow [mA]
    dist_x0: float = 0.0  # the load's zero offset x0 in m_L*sin(r*(x1 - x0)) [m]
    dist_a_s: float = 0.0  # static friction at rest [N]; at or below dist_a: none (Coulomb a only)
    dist_v_s: float = 0.0  # Stribeck velocity v_s [m/s]
    struct_m: float = 0.0  # load mass behind the structure's spring, part of m [kg]
    struct_k: float = 0.0  # structure stiffness k_s [N/m]; 0 = rigid (no structural mode)
    struct_c: float = 0.0  # structure damping c_s [N s/m]

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> RigEffects:
        """From plant parameters (missing keys: off); ValueError, one line, if the structure does not fit m."""
        reason = rig_inconsistency(p)
        if reason:
            raise ValueError(reason)
        return cls(**{f.name: float(p[f.name]) for f in dataclasses.fields(cls) if f.name in p})

    @property
    def any(self) -> bool:
        """Is any effect on (else the plant is (7) with (6) exactly)?"""
        return self.valve_omega > 0.0 or self.valve_stroke > 0.0 or self.valve_null != 0.0 or self.dist_x0 != 0.0 \
            or self.dist_a_s > 0.0 or self.struct_k > 0.0

    @property
    def omega_s(self) -> float:
        """The structural mode's natural frequency sqrt(k_s/m_s) [rad/s] (0 when off)."""
        return math.sqrt(self.struct_k / self.struct_m) if self.struct_k > 0.0 else 0.0

    def kernel_params(self) -> tuple[float, ...]:
        """The rig parameters `advance_kernel` takes after valve_tau, in its order."""
        return (self.valve_omega, self.valve_zeta, self.valve_stroke, self.valve_null, self.dist_x0, self.dist_a_s,
                self.dist_v_s, self.struct_m, self.struct_k, self.struct_c)


def kernel_params(p: EHAParams, rig: RigEffects | None = None) -> tuple[float | bool, ...]:
    """The parameters `advance_kernel` takes after (states, u, dt, n), in its order."""
    return (*rhs_params(p), float(p.valve_tau), *(rig or RigEffects()).kernel_params())


@dataclass
class EHAPlant:
    """Explicit-state plant: call `advance(u, dt)` once per control period."""

    p: EHAParams
    substeps: int
    rig: RigEffects = field(default_factory=RigEffects)
    x1: float = 0.0
    x2: float = 0.0
    x3: float = 0.0
    i_valve: float = 0.0  # effective valve current after the optional lag [mA]
    xv: float = 0.0  # spool position as the current that holds it [mA] (rig effect valve_omega)
    vv: float = 0.0  # its rate [mA/s]
    y: float = 0.0  # load mass position [m] (rig effect struct_k)
    vy: float = 0.0  # its velocity [m/s]
    t: float = 0.0

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        self._kernel_of: tuple[EHAParams, RigEffects, tuple[float | bool, ...]] | None = None

    @property
    def state(self) -> tuple[float, float, float]:
        return self.x1, self.x2, self.x3

    def reset(self, x1: float = 0.0, x2: float = 0.0, x3: float = 0.0) -> None:
        """At (x1, x2, x3), the spool at 0 mA and the load mass with the piston (its spring relaxed)."""
        self.x1, self.x2, self.x3, self.i_valve, self.t = x1, x2, x3, 0.0, 0.0
        self.xv, self.vv, self.y, self.vy = 0.0, 0.0, x1, x2

    def advance(self, u: float, dt: float, substeps: int | None = None) -> None:
        """Integrate the plant over dt with u held (ZOH), `substeps` RK4 steps (default: the plant's): the numba
        kernel."""
        self._advance(advance_kernel, u, dt, substeps)

    def advance_python(self, u: float, dt: float, substeps: int | None = None) -> None:
        """`advance` with the same integrator in plain Python: the reference the kernel is tested against."""
        self._advance(advance_python, u, dt, substeps)

    def _params(self) -> tuple[float | bool, ...]:
        k = self._kernel_of
        if k is None or k[0] is not self.p or k[1] is not self.rig:  # p, rig may be replaced (live parameters)
            self._kernel_of = k = (self.p, self.rig, kernel_params(self.p, self.rig))
        return k[2]

    def _advance(self, integrate: Advance, u: float, dt: float, substeps: int | None) -> None:
        q = self._params()
        n = self.substeps if substeps is None else operator.index(substeps)  # a float is a TypeError, as in range()
        (self.x1, self.x2, self.x3, self.i_valve, self.xv, self.vv, self.y, self.vy) = integrate(
            self.x1, self.x2, self.x3, self.i_valve, self.xv, self.vv, self.y, self.vy, float(u), float(dt), n, *q)
        self.t += dt

    def disturbance(self) -> float:
        """The force on the piston that (7) with the model's mass m leaves out, A*x3 - k*x1 - b*x2 - m*x2' [N]:
        (6) itself without rig effects, and what the DOB ideally estimates with them."""
        p = self.p
        if not self.rig.any:
            return disturbance(p, self.x1, self.x2)
        q = self._params()  # x2' does not depend on the valve current: 0 mA is passed
        acc = rig_rhs_python(self.x1, self.x2, self.x3, self.xv, self.vv, self.y, self.vy, 0.0, *q[:12],
                             *q[13:])[1]
        return p.A * self.x3 - p.k * self.x1 - p.b * self.x2 - p.m * acc


@dataclass
class SensorModel:
    """Optional sensor offsets, noise and quantization (off when all zero), applied in that order."""

    noise_x1: float = 0.0
    noise_x2: float = 0.0
    noise_x3: float = 0.0
    quant_x1: float = 0.0
    quant_x3: float = 0.0
    seed: int = 1
    offset_x1: float = 0.0  # position sensor offset (zero error) [m]
    offset_x3: float = 0.0  # load-pressure offset (the two pressure sensors' offsets' difference) [Pa]
    _rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> SensorModel:
        return cls(
            float(p.get("noise_x1", 0.0)), float(p.get("noise_x2", 0.0)), float(p.get("noise_x3", 0.0)),
            float(p.get("quant_x1", 0.0)), float(p.get("quant_x3", 0.0)), int(p.get("noise_seed", 1)),
            float(p.get("offset_x1", 0.0)), float(p.get("offset_x3", 0.0)),
        )

    def measure(self, x1: float, x2: float, x3: float) -> tuple[float, float, float]:
        if self.offset_x1:
            x1 += self.offset_x1
        if self.offset_x3:
            x3 += self.offset_x3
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
