"""Position tracking controllers, ROS-free: the DOB-based law (25)-(29) and the PI baseline.

Symbols follow the paper: e0 = int(x1 - x1d) [m s], e1 = x1 - x1d [m], e2 = x2 - x2* [m/s],
e3 = x3 - x3* [Pa]; x2* = x1d' - K1v e1 [m/s]; x3d (25) and x3* (28) [Pa]; u [mA].
theta_hat [-] is the estimate of the valve's flow gain relative to the model's (gamma*kv*sqrt(Ps)):
the IO linearization (29) divides by it; i0_hat [mA], the valve's null bias, is added to the current;
`flow_adaptation` estimates both (docs/design.md "Flow-gain adaptation").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from eha_control.control.flow_adaptation import FlowAdaptation, filter_coefficient
from eha_control.control.reference import Ref
from eha_control.model.eha import EHAParams
from eha_control.param_specs import ENUMS

LAWS = ENUMS["law"]
FLOW_VELOCITY = ENUMS["flow_velocity"]


@dataclass(frozen=True)
class Gains:
    """Controller gains; one immutable object, swapped atomically between steps."""

    law: str  # comp: (27)-(29) with d_hat and VSC; nocomp: (37); pi: PI + velocity FF
    K0: float  # [1/s^3]
    K1: float  # [1/s^2]
    K2: float  # [1/s]
    K3: float  # [1/s]
    K1v: float  # [1/s]
    K0v: float  # flow-velocity integral gain: alpha*(x1d' - K1v e1 - K0v e0) is the flow term [1/s^2]
    d_tilde_max: float  # VSC amplitude [N]
    tanh_h: float  # tanh slope [1/(unit of sigma)]
    p0: float  # sigma weight on e0
    p1: float  # sigma weight on e1
    p2: float  # sigma weight on e2
    flow_velocity: str  # desired: alpha*x2*, measured: alpha*x2 (literal (27))
    ff_lead: float  # feed-forward lead [control periods]; 0.5 centres it on the held period
    dhat_rate: float  # 1: use the backward-difference d_hat' in x3*', 0: neglect it
    pi_Kp: float  # [mA/m]
    pi_Ki: float  # [mA/(m s)]
    pi_Kff: float  # [mA/(m/s)]
    u_max: float  # [mA]
    Kd3: float  # dynamic pressure feedback: u_b -= Kd3*(e3 - e3_lp), signed (sampled-data damping) [1/s]
    Kd2: float  # dynamic velocity feedback: u_b -= Kd2*alpha*(e2 - e2_lp), signed [-]
    Kd3d: float  # the pressure feedback one period late: u_b -= Kd3d*(e3 - e3_lp) of the last step, signed [1/s]
    dpf_hz: float  # corner of the low-passes e3_lp, e2_lp: the feedback acts on what lies above [Hz]
    adapt: float  # 1: adapt theta_hat (comp and nocomp laws), 0: hold it
    adapt_rate: float  # rate at which theta_hat follows the flow balance when excited [1/s]
    adapt_filter_hz: float  # low-pass of both sides of the flow balance [Hz]
    adapt_v_min: float  # commanded flow (as piston velocity) below which theta_hat is held [m/s]
    theta_min: float  # projection: lower bound of theta_hat [-]
    theta_max: float  # projection: upper bound of theta_hat [-]
    null_rate: float  # rate at which i0_hat, the valve's null bias, follows the flow balance (0: held) [1/s]
    null_max: float  # projection: |i0_hat| <= null_max [mA]

    def __post_init__(self) -> None:
        problems = validate_gains(self)
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> Gains:
        kw: dict[str, Any] = {}
        for name, f in cls.__dataclass_fields__.items():
            kw[name] = str(p[name]) if f.type == "str" else float(p[name])  # bools -> 0.0/1.0
        return cls(**kw)

    def with_(self, **changes: Any) -> Gains:
        return replace(self, **changes)


def validate_gains(g: Gains) -> list[str]:
    """Reasons the gain set is unusable (empty when fine)."""
    out = []
    if g.law not in LAWS:
        out.append(f"law must be one of {LAWS}")
    if g.flow_velocity not in FLOW_VELOCITY:
        out.append(f"flow_velocity must be one of {FLOW_VELOCITY}")
    for name in ("Kd3", "Kd2", "Kd3d"):  # signed: their sign depends on where the aliased hydraulic mode lies
        if not math.isfinite(getattr(g, name)):
            out.append(f"{name} must be finite")
    for name in ("K0", "K1", "K2", "K3", "K1v", "K0v", "d_tilde_max", "tanh_h", "p0", "p1", "p2", "dpf_hz",
                 "ff_lead", "dhat_rate", "pi_Kp", "pi_Ki", "pi_Kff", "u_max", "adapt", "adapt_rate",
                 "adapt_filter_hz", "adapt_v_min", "theta_min", "theta_max", "null_rate", "null_max"):
        v = getattr(g, name)
        if not math.isfinite(v):
            out.append(f"{name} must be finite")
        elif v < 0.0:
            out.append(f"{name} must be >= 0")
    if g.u_max <= 0.0:
        out.append("u_max must be > 0")
    if not out and not 0.0 < g.theta_min <= 1.0 <= g.theta_max:
        out.append("theta_min and theta_max must satisfy 0 < theta_min <= 1 <= theta_max")
    if not out and not error_dynamics_hurwitz(g):
        out.append("K0, K1, K2, K1v do not make the tracking-error matrix Am of (31) Hurwitz")
    return out


def error_dynamics_hurwitz(g: Gains) -> bool:
    """Routh-Hurwitz for det(sI - Am) = s^3 + (K1v + K2) s^2 + (K1v K2 + K1) s + K0."""
    a2, a1, a0 = g.K1v + g.K2, g.K1v * g.K2 + g.K1, g.K0
    return a2 > 0.0 and a1 > 0.0 and a0 > 0.0 and a2 * a1 > a0


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class TrackingController:
    """The paper's controller in sampled-data form; also runs (37) and the PI baseline.

    step() is called once per period with the reference, the measured state and d_hat, and
    returns the current held until the next call. Gains are swapped with set_gains().

    Flow-gain adaptation (gains.adapt): u = u_b/(theta_hat*g*sqrt(dp)) + i0_hat, theta_hat and the null
    bias i0_hat from the flow balance of the pressure equation (`flow_adaptation`). step(adapt=False) and a
    saturated last command hold them; the node calls idle() when it sends 0 mA instead of a step.
    """

    def __init__(self, model: EHAParams, gains: Gains, dt: float) -> None:
        if dt <= 0.0:
            raise ValueError("dt must be > 0")
        self.model = model
        self.gains = gains
        self.dt = dt
        self.e0 = 0.0  # int(x1 - x1d) [m s]
        self.pi_int = 0.0  # PI integral of (x1d - x1) [m s]
        self.d_hat_prev = 0.0
        self.saturated = False
        self.flow = FlowAdaptation()  # theta_hat and its estimator's state
        self.set_gains(gains)
        self._dp = model.Ps  # Ps - sgn(u)*x3 of the last tracking step [Pa]
        self._u_last = 0.0  # the last current sent [mA]
        self.e3_lp = 0.0  # low-passed e3 of the dynamic pressure feedback [Pa]
        self.e2_lp = 0.0  # low-passed e2 of the dynamic velocity feedback [m/s]
        self.e3_hp_prev = 0.0  # e3 - e3_lp of the last step, for Kd3d [Pa]

    def reset(self) -> None:
        self.e0 = 0.0
        self.pi_int = 0.0
        self.d_hat_prev = 0.0
        self.saturated = False
        self._u_last = 0.0
        self.e3_lp = self.e2_lp = self.e3_hp_prev = 0.0
        self.flow.reset()

    @property
    def theta_hat(self) -> float:
        """Flow-gain estimate: plant flow gain / model flow gain [-]."""
        return self.flow.theta_hat

    @property
    def i0_hat(self) -> float:
        """Null-bias estimate: the current at which the valve delivers no flow [mA]."""
        return self.flow.i0_hat

    def set_gains(self, gains: Gains) -> None:
        """Swap the whole gain set at once (called between two steps); theta_hat, i0_hat kept within the new bounds."""
        self.gains = gains
        self.flow.clamp(gains.theta_min, gains.theta_max)
        self.flow.i0_hat = max(-gains.null_max, min(gains.null_max, self.flow.i0_hat))
        self._c_dpf = filter_coefficient(gains.dpf_hz, self.dt)  # the damping's low-pass, per step [-]
        self._c_adapt = filter_coefficient(gains.adapt_filter_hz, self.dt)  # the flow balance's [-]

    def step(self, ref: Ref, x1: float, x2: float, x3: float, d_hat: float, adapt: bool = True) -> float:
        """The current for this sample [mA]; adapt=False holds theta_hat (as does a saturated last step)."""
        g, p = self.gains, self.model
        if g.law == "pi":
            u = self._pi(ref, x1)
        else:
            if g.adapt > 0.0:
                self.flow.observe(x1, x3, p.alpha, p.beta, self.dt, self._c_adapt,
                                  g.adapt_rate, p.alpha * g.adapt_v_min, g.theta_min, g.theta_max, adapt,
                                  g.null_rate, g.null_max)
            u = self._tracking(ref, x1, x2, x3, d_hat)
        out = _clamp(u, g.u_max)
        self.saturated = out != u
        self._u_last = out
        if g.law != "pi" and g.adapt > 0.0:
            c = p.g * math.sqrt(self._dp)  # model flow per mA at this current's sign [Pa/(s mA)]
            self.flow.commanded(x1, x3, c * out, c, not self.saturated)
        return out

    def idle(self) -> None:
        """The node sent 0 mA instead of a step (stale input): the next step has no command to learn from."""
        self.flow.forget()

    def _tracking(self, ref: Ref, x1: float, x2: float, x3: float, d_hat: float) -> float:
        """(25)-(29) with the tanh VSC of Remark 5 and the sign rule of Remark 4."""
        p, g = self.model, self.gains
        x1d, v1d, a1d, j1d = ref
        comp = g.law == "comp"
        dh = d_hat if comp else 0.0
        m, A, k, b = p.m, p.A, p.k, p.b
        e0 = self.e0
        e1 = x1 - x1d
        x2s = v1d - g.K1v * e1  # backstepping virtual velocity x2* [m/s]
        e2 = x2 - x2s
        c1 = k - b * g.K1v + m * g.K1v * g.K1v - m * g.K1
        c2 = b - m * g.K1v - m * g.K2
        # Feed-forward terms lead by ff_lead: the held current acts over the whole period.
        tau = g.ff_lead * self.dt
        v_ff = v1d + tau * a1d + 0.5 * tau * tau * j1d
        a_ff = a1d + tau * j1d
        x3d = (m * a_ff + b * v_ff + k * x1d) / A  # flatness (25) [Pa]
        x3d_dot = (m * j1d + b * a_ff + k * v_ff) / A
        # Model-based derivatives of the errors (d_hat stands in for d).
        x2_dot = (-k * x1 - b * x2 + A * x3 - dh) / m
        e1_dot = x2 - v1d
        e2_dot = x2_dot - a1d + g.K1v * e1_dot
        vsc = vsc_dot = 0.0
        if comp and g.d_tilde_max > 0.0:
            sigma = g.p0 * e0 + g.p1 * e1 + g.p2 * e2
            th = math.tanh(g.tanh_h * sigma)
            vsc = g.d_tilde_max * th
            vsc_dot = g.d_tilde_max * g.tanh_h * (1.0 - th * th) * (g.p0 * e1 + g.p1 * e1_dot + g.p2 * e2_dot)
        x3s = x3d + (-m * g.K0 * e0 + c1 * e1 + c2 * e2 + dh - vsc) / A  # (28) [Pa]
        dh_dot = g.dhat_rate * (dh - self.d_hat_prev) / self.dt
        self.d_hat_prev = dh
        x3s_dot = x3d_dot + (-m * g.K0 * e1 + c1 * e1_dot + c2 * e2_dot + dh_dot - vsc_dot) / A
        e3 = x3 - x3s
        # the pressure and velocity errors e3, e2 above dpf_hz: the hydraulic mode's ringing, not the
        # motion and the load the law asks for
        e3_hp, e2_hp = e3 - self.e3_lp, e2 - self.e2_lp
        self.e3_lp += self._c_dpf * e3_hp
        self.e2_lp += self._c_dpf * e2_hp
        # sampled-data damping of the hydraulic mode [Pa/s]; the late term turns the phase where the mode aliases
        damping = g.Kd3 * e3_hp + g.Kd2 * p.alpha * e2_hp + g.Kd3d * self.e3_hp_prev
        self.e3_hp_prev = e3_hp
        v_flow = v_ff - g.K1v * e1 - g.K0v * e0 if g.flow_velocity == "desired" else x2
        ub = p.alpha * v_flow + p.beta * x3 - g.K3 * e3 + x3s_dot - damping  # u_b of (29)
        s = 1.0 if ub >= 0.0 else -1.0
        dp = p.Ps - s * x3
        # Remark 3: keep the square root away from zero.
        dp = dp if dp > 1e-3 * p.Ps else 1e-3 * p.Ps
        # conditional integration: no wind-up of e0 (it drives K0v's flow and K0's force) while the current
        # saturates in the direction the error asks for (u grows with -e1)
        if not (self.saturated and self._u_last * e1 < 0.0):
            self.e0 = e0 + self.dt * e1
        self._dp = dp
        return ub / (self.flow.theta_hat * p.g * math.sqrt(dp)) + self.flow.i0_hat  # (29), opening + null bias

    def _pi(self, ref: Ref, x1: float) -> float:
        """PI on position error with velocity feed-forward (Section V baseline)."""
        g = self.gains
        e = ref[0] - x1
        u = g.pi_Kff * ref[1] + g.pi_Kp * e + g.pi_Ki * self.pi_int
        # Conditional integration: no wind-up while saturated in the error's direction.
        if abs(u) < g.u_max or (u > 0.0) != (e > 0.0):
            self.pi_int += self.dt * e
        return u
