"""The EHA model, ROS-free: the parameters of (7), the disturbance (6) and the right-hand side of (7).

State x = (x1, x2, x3): piston position [m], velocity [m/s], load pressure [Pa]; input u: servo-valve
current [mA]. Shared by the simulator (the truth it integrates) and the model-based DOB and controller.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


def sgn(v: float) -> float:
    """Signum with sgn(0) = 0."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@dataclass(frozen=True)
class EHAParams:
    """Model (7) parameters (SI, u in mA) and the disturbance (6)."""

    m: float  # mass [kg]
    A: float  # piston area [m^2]
    k: float  # spring [N/m]
    b: float  # viscous damping [N s/m]
    Ps: float  # supply pressure [Pa]
    alpha: float  # [Pa/m]
    beta: float  # [1/s]
    gamma: float  # valve coefficient; flow gain is gamma*kv
    kv: float  # torque-motor gain [m/mA]
    dist_a: float = 0.0  # Coulomb friction a [N]
    dist_m_L: float = 0.0  # load amplitude m_L [N]
    dist_r: float = 0.0  # r [rad/m]
    disturbance_enabled: bool = False
    valve_tau: float = 0.0  # servo-valve lag [s], 0 = ideal

    @property
    def g(self) -> float:
        """Flow gain gamma*kv [Pa/(s mA sqrt(Pa))]."""
        return self.gamma * self.kv

    @property
    def omega_h(self) -> float:
        """Hydraulic natural frequency sqrt(alpha*A/m) [rad/s]."""
        return math.sqrt(self.alpha * self.A / self.m)

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> EHAParams:
        names = cls.__dataclass_fields__.keys()
        values: dict[str, Any] = {n: (bool(p[n]) if n == "disturbance_enabled" else float(p[n]))
                                  for n in names if n in p}
        return cls(**values)


def disturbance(p: EHAParams, x1: float, x2: float) -> float:
    """d = a*sgn(x2) + m_L*sin(r*x1) [N], eq. (6); 0 when disabled."""
    if not p.disturbance_enabled:
        return 0.0
    return p.dist_a * sgn(x2) + p.dist_m_L * math.sin(p.dist_r * x1)


def rhs(x1: float, x2: float, x3: float, u: float, m: float, A: float, k: float, b: float, Ps: float, alpha: float,
        beta: float, g: float, dist_on: bool, a: float, m_L: float, r: float) -> tuple[float, float, float]:
    """Right-hand side of (7) with the disturbance (6) for spool current u [mA], the parameters one by one.

    Plain float arithmetic and `math` only: eha_sim compiles this very function with numba for the plant's
    integrator (eha_sim/kernel.py), so the model is written once. Same arithmetic, in the same order, as
    `disturbance` and the model, so results are bit-identical to evaluating them directly.
    """
    if dist_on:
        d = a * (1.0 if x2 > 0.0 else (-1.0 if x2 < 0.0 else 0.0)) + m_L * math.sin(r * x1)
    else:
        d = 0.0
    dp = Ps - (1.0 if u > 0.0 else (-1.0 if u < 0.0 else 0.0)) * x3
    flow = g * math.sqrt(dp if dp > 0.0 else 0.0) * u
    return x2, (-k * x1 - b * x2 + A * x3 - d) / m, -alpha * x2 - beta * x3 + flow


RhsParams = tuple[float, float, float, float, float, float, float, float, bool, float, float, float]


def rhs_params(p: EHAParams) -> RhsParams:
    """The parameters `rhs` takes after (x1, x2, x3, u), in its order, as floats (and the disturbance switch)."""
    return (float(p.m), float(p.A), float(p.k), float(p.b), float(p.Ps), float(p.alpha), float(p.beta),
            float(p.g), bool(p.disturbance_enabled), float(p.dist_a), float(p.dist_m_L), float(p.dist_r))


def make_rhs(p: EHAParams) -> Callable[[float, float, float, float], tuple[float, float, float]]:
    """f(x1, x2, x3, u) = `rhs` with the parameters of p bound."""
    q = rhs_params(p)

    def f(x1: float, x2: float, x3: float, u: float) -> tuple[float, float, float]:
        return rhs(x1, x2, x3, u, *q)

    return f


def rhs_arrays(m: float, A: float, k: float, b: float, Ps: float, alpha: float, beta: float, g: float,
               a: float, m_L: float, r: float, x1: Any, x2: Any, x3: Any, u: Any) -> tuple[Any, Any, Any]:
    """The right-hand side of (7) with (6) for numpy arrays of states and currents (one evaluation per
    element), the parameters given one by one: what a fit that varies them evaluates (`identify`)."""
    import numpy as np

    d = a * np.sign(x2) + m_L * np.sin(r * x1)
    flow = g * np.sqrt(np.maximum(Ps - np.sign(u) * x3, 0.0)) * u
    return x2, (-k * x1 - b * x2 + A * x3 - d) / m, -alpha * x2 - beta * x3 + flow


def derivatives(p: EHAParams, x1: float, x2: float, x3: float, u: float) -> tuple[float, float, float]:
    """Right-hand side of (7) for spool current u [mA] (one evaluation of `make_rhs(p)`)."""
    return make_rhs(p)(x1, x2, x3, u)
