"""Flow-gain adaptation, ROS-free: theta_hat, the valve's flow gain relative to the model's, and i0_hat, its
null bias.

The pressure equation of (7) balances the flow the valve delivers against what moves the piston and
compresses the oil:

    x3' + alpha*x2 + beta*x3 = theta * w,   w = g*sqrt(Ps - sgn(u)*x3)*u   [Pa/s]

with w the flow the model predicts for the current u (g = gamma*kv) and theta the plant's flow gain
over the model's. A wrong gamma, a sagging supply (sqrt(Ps)) or a wrong alpha (the flow per unit of
velocity) all show up as theta != 1, and no force estimate (the DOB) can see them. Over one period
the balance is sampled as

    y_k = (x3_k - x3_{k-1})/dt + alpha*(x1_k - x1_{k-1})/dt + beta*(x3_k + x3_{k-1})/2 = theta * w_{k-1}

(w_{k-1}: the current held over the period; the displacement over the period is the exact integral of x2,
where the trapezoid of two velocity samples is not: the friction's chatter at rest biased it by the
equivalent of 0.02 mA), both sides low-pass filtered alike (the hydraulic ringing and sensor noise are not
flow), and theta_hat follows a normalized gradient of the equation
error (yf - theta_hat*wf)^2, projected onto [theta_min, theta_max]:

    theta_hat += dt*rate * wf*(yf - theta_hat*wf) / (wf^2 + (alpha*v_min)^2)

It learns while the filtered commanded flow is larger than alpha*v_min (a dead zone: holding a
position commands only the leakage flow, whose balance the friction's stick-slip and the sampling
blur, and an update there drifted theta_hat by 1e-3/s); a saturated command and a missing one (stale
inputs) teach nothing either.

A valve's null bias i0 (no flow at u = i0) is a flow offset, -theta*c*i0 with c = g*sqrt(Ps - sgn(u)*x3) the
model flow per mA: taken for a gain error, it swings theta_hat with the sign of the flow. So the balance is
fitted as theta*(w - i0*c): the regressor of theta_hat is the flow of the valve opening u - i0_hat, and
i0_hat follows the same equation error at its own, slower rate (below the reference's frequencies, so a
gain error, which follows the flow, is not taken for an offset), in and out of the dead zone (the null
bias shows most at rest), projected onto [-i0_max, i0_max]:

    eps = yf - theta_hat*(wf - i0_hat*cf),   i0_hat -= dt*rate_0 * eps / (theta_hat*cf)

The controller adds i0_hat to its current. The theory (convergence, the bounds) is in docs/design.md
"Flow-gain adaptation".
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class FlowAdaptation:
    """theta_hat and the estimator's explicit state; the controller calls observe() then commanded()."""

    theta_hat: float = 1.0  # plant flow gain / model flow gain [-]
    i0_hat: float = 0.0  # the valve's null bias: the current of no flow [mA]
    prev: tuple[float, float, float, float] | None = None  # (x1 [m], x3 [Pa], w [Pa/s], c [Pa/(s mA)]) of
    # the last command
    prev_learns: bool = False  # the last command reached the valve as computed (not saturated)
    yf: float = 0.0  # filtered flow balance y [Pa/s]
    wf: float = 0.0  # filtered model flow w [Pa/s]
    cf: float = 0.0  # filtered model flow per mA c [Pa/(s mA)]
    updates: int = 0  # steps that moved theta_hat
    held: int = 0  # steps that held it (saturated, stale, or adaptation off for the step)

    def reset(self) -> None:
        self.theta_hat, self.prev, self.prev_learns, self.yf, self.wf = 1.0, None, False, 0.0, 0.0
        self.i0_hat = self.cf = 0.0

    def forget(self) -> None:
        """No command was sent for the last sample (stale inputs): the next one has no pair."""
        self.prev = None

    def clamp(self, lo: float, hi: float) -> None:
        self.theta_hat = lo if self.theta_hat < lo else (hi if self.theta_hat > hi else self.theta_hat)

    def observe(self, x1: float, x3: float, alpha: float, beta: float, dt: float, c: float,
                rate: float, w_min: float, lo: float, hi: float, learn: bool,
                rate_0: float = 0.0, i0_max: float = 0.0) -> None:
        """The pair of the period that ends at this sample (x1, x3); one projected step when learn.

        c: the filter's coefficient 1 - exp(-2 pi f dt); w_min: alpha*v_min [Pa/s]; rate_0 [1/s] and
        i0_max [mA]: the null bias's rate and bound (0: i0_hat held)."""
        if self.prev is None:
            self.held += 1
            return
        x1p, x3p, w, cp = self.prev
        y = (x3 - x3p) / dt + alpha * (x1 - x1p) / dt + beta * 0.5 * (x3 + x3p)
        self.yf += c * (y - self.yf)
        self.wf += c * (w - self.wf)
        self.cf += c * (cp - self.cf)
        if not (learn and self.prev_learns):
            self.held += 1
            return
        phi = self.wf - self.i0_hat * self.cf  # the model flow of the valve opening u - i0_hat [Pa/s]
        eps = self.yf - self.theta_hat * phi  # the balance's equation error [Pa/s]
        if rate_0 > 0.0 and self.cf > 0.0:
            i0 = self.i0_hat - dt * rate_0 * eps / (self.theta_hat * self.cf)
            self.i0_hat = -i0_max if i0 < -i0_max else (i0_max if i0 > i0_max else i0)
        if abs(phi) < w_min:
            self.held += 1
            return
        self.theta_hat += dt * rate * phi * eps / (phi * phi + w_min * w_min)
        self.clamp(lo, hi)
        self.updates += 1

    def commanded(self, x1: float, x3: float, w: float, c: float, learns: bool) -> None:
        """The command just sent: w the model flow of the current held until the next sample [Pa/s], c the
        model flow per mA there [Pa/(s mA)]."""
        self.prev = (x1, x3, w, c)
        self.prev_learns = learns


def filter_coefficient(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass coefficient at cutoff_hz for sample period dt."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
