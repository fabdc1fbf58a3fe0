"""Disturbance estimators: the DOB (8)-(9) and the Friedland estimator (36), ROS-free.

Both take the measured state (x1 [m], x2 [m/s], x3 [Pa]) once per sample and return d_hat [N].
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

from eha_control.model.eha import EHAParams, sgn
from eha_control.param_specs import ENUMS


@dataclass
class DisturbanceObserver:
    """DOB (8)-(9), forward-Euler at the sample period.

    x2_hat' = (-k x1 - b x2 + A x3 - d_hat)/m,  d_hat = -KP (x2 - x2_hat) - KI int(x2 - x2_hat).
    Its error d~ = d - d_hat obeys d~ = s^2/(s^2 + (KP/m) s + KI/m) d (see `error_tf`).
    """

    model: EHAParams
    KP: float  # [N/(m/s)]
    KI: float  # [N/m]
    x2_hat: float = 0.0  # velocity estimate [m/s]
    integ: float = 0.0  # int(x2 - x2_hat) [m]

    def reset(self) -> None:
        self.x2_hat = 0.0
        self.integ = 0.0

    def update(self, x1: float, x2: float, x3: float, dt: float) -> float:
        """d_hat from the sample at time k, then advance the observer to k+1."""
        p = self.model
        err = x2 - self.x2_hat
        d_hat = -self.KP * err - self.KI * self.integ
        self.integ += dt * err
        self.x2_hat += dt * (-p.k * x1 - p.b * x2 + p.A * x3 - d_hat) / p.m
        return d_hat


def error_tf(KP: float, KI: float, m: float, w: float) -> complex:
    """Derived DOB error transfer function H(jw) = s^2/(s^2 + (KP/m) s + KI/m).

    The paper's (10) omits the 1/m: with m = 0.5 the real cutoff is sqrt(2) higher.
    """
    s = 1j * w
    return s * s / (s * s + (KP / m) * s + KI / m)


def error_tf_paper(KP: float, KI: float, w: float) -> complex:
    """The paper's (10): s^2/(s^2 + KP s + KI)."""
    s = 1j * w
    return s * s / (s * s + KP * s + KI)


def error_gain_db(h: complex) -> float:
    return 20.0 * math.log10(abs(h)) if h != 0 else -math.inf


def error_phase_deg(h: complex) -> float:
    return math.degrees(cmath.phase(h))


@dataclass
class FriedlandEstimator:
    """Friedland-type friction estimator (36), forward-Euler.

    d_hat = a_hat sgn(x2),  a_hat = z - Ka |x2|^mu,
    z' = Ka mu |x2|^(mu-1) (1/m)(-k x1 - b x2 + A x3 - a_hat sgn(x2)) sgn(x2).
    """

    model: EHAParams
    Ka: float
    mu: float
    z: float = 0.0

    def reset(self) -> None:
        self.z = 0.0

    def update(self, x1: float, x2: float, x3: float, dt: float) -> float:
        p = self.model
        ax = abs(x2)
        s = sgn(x2)
        a_hat = self.z - self.Ka * ax**self.mu
        rate = self.Ka * self.mu * ax ** (self.mu - 1.0)
        self.z += dt * rate * (-p.k * x1 - p.b * x2 + p.A * x3 - a_hat * s) / p.m * s
        return a_hat * s


@dataclass
class NoEstimator:
    """d_hat = 0."""

    def reset(self) -> None:
        pass

    def update(self, x1: float, x2: float, x3: float, dt: float) -> float:
        return 0.0


Estimator = DisturbanceObserver | FriedlandEstimator | NoEstimator


def make_estimator(model: EHAParams, p: dict) -> Estimator:
    """Estimator chosen by the dob_node parameter `estimator` (dob | friedland | none)."""
    kind = str(p.get("estimator", "dob"))
    if kind == "dob":
        return DisturbanceObserver(model, float(p["KP"]), float(p["KI"]))
    if kind == "friedland":
        return FriedlandEstimator(model, float(p["Ka"]), float(p["mu"]))
    if kind == "none":
        return NoEstimator()
    raise ValueError(f"unknown estimator '{kind}' ({' | '.join(ENUMS['estimator'])})")
