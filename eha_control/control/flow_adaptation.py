"""Flow-gain adaptation, ROS-free: theta_hat, the valve's flow gain relative to the model's.

The pressure equation of (7) balances the flow the valve delivers against what moves the piston and
compresses the oil:

    x3' + alpha*x2 + beta*x3 = theta * w,   w = g*sqrt(Ps - sgn(u)*x3)*u   [Pa/s]

with w the flow the model predicts for the current u (g = gamma*kv) and theta the plant's flow gain
over the model's. A wrong gamma, a sagging supply (sqrt(Ps)) or a wrong alpha (the flow per unit of
velocity) all show up as theta != 1, and no force estimate (the DOB) can see them. Over one period
the balance is sampled as

    y_k = (x3_k - x3_{k-1})/dt + alpha*(x2_k + x2_{k-1})/2 + beta*(x3_k + x3_{k-1})/2 = theta * w_{k-1}

(w_{k-1}: the current held over the period), both sides low-pass filtered alike (the hydraulic
ringing and sensor noise are not flow), and theta_hat follows a normalized gradient of the equation
error (yf - theta_hat*wf)^2, projected onto [theta_min, theta_max]:

    theta_hat += dt*rate * wf*(yf - theta_hat*wf) / (wf^2 + (alpha*v_min)^2)

It learns while the filtered commanded flow is larger than alpha*v_min (a dead zone: holding a
position commands only the leakage flow, whose balance the friction's stick-slip and the sampling
blur, and an update there drifted theta_hat by 1e-3/s); a saturated command and a missing one (stale
inputs) teach nothing either. The theory
(convergence, the bounds) is in docs/design.md "Flow-gain adaptation".
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class FlowAdaptation:
    """theta_hat and the estimator's explicit state; the controller calls observe() then commanded()."""

    theta_hat: float = 1.0  # plant flow gain / model flow gain [-]
    prev: tuple[float, float, float] | None = None  # (x2 [m/s], x3 [Pa], w [Pa/s]) of the last command
    prev_learns: bool = False  # the last command reached the valve as computed (not saturated)
    yf: float = 0.0  # filtered flow balance y [Pa/s]
    wf: float = 0.0  # filtered model flow w [Pa/s]
    updates: int = 0  # steps that moved theta_hat
    held: int = 0  # steps that held it (saturated, stale, or adaptation off for the step)

    def reset(self) -> None:
        self.theta_hat, self.prev, self.prev_learns, self.yf, self.wf = 1.0, None, False, 0.0, 0.0

    def forget(self) -> None:
        """No command was sent for the last sample (stale inputs): the next one has no pair."""
        self.prev = None

    def clamp(self, lo: float, hi: float) -> None:
        self.theta_hat = lo if self.theta_hat < lo else (hi if self.theta_hat > hi else self.theta_hat)

    def observe(self, x2: float, x3: float, alpha: float, beta: float, dt: float, c: float,
                rate: float, w_min: float, lo: float, hi: float, learn: bool) -> None:
        """The pair of the period that ends at this sample (x2, x3); one projected step when learn.

        c: the filter's coefficient 1 - exp(-2 pi f dt); w_min: alpha*v_min [Pa/s]."""
        if self.prev is None:
            self.held += 1
            return
        x2p, x3p, w = self.prev
        y = (x3 - x3p) / dt + alpha * 0.5 * (x2 + x2p) + beta * 0.5 * (x3 + x3p)
        self.yf += c * (y - self.yf)
        self.wf += c * (w - self.wf)
        wf = self.wf
        if not (learn and self.prev_learns) or abs(wf) < w_min:
            self.held += 1
            return
        self.theta_hat += dt * rate * wf * (self.yf - self.theta_hat * wf) / (wf * wf + w_min * w_min)
        self.clamp(lo, hi)
        self.updates += 1

    def commanded(self, x2: float, x3: float, w: float, learns: bool) -> None:
        """The command just sent: w the model flow of the current held until the next sample [Pa/s]."""
        self.prev = (x2, x3, w)
        self.prev_learns = learns


def filter_coefficient(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass coefficient at cutoff_hz for sample period dt."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
