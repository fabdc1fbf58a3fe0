"""Reference profiles x1d(t) with the three derivatives the flatness-based x3d needs.

Each profile returns (x1d [m], x1d' [m/s], x1d'' [m/s^2], x1d''' [m/s^3]).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from eha_control.param_specs import ENUMS
from eha_control.stamps import stamp_ns

Ref = tuple[float, float, float, float]
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Reference:
    """One reference generator; `profile` is sine | step | chirp | multisine | ident."""

    profile: str
    amplitude: float  # [m]
    frequency: float = 1.0  # [Hz]
    step_time: float = 0.5  # [s]
    step_rise: float = 0.2  # [s]
    chirp_f0: float = 0.2  # [Hz]
    chirp_f1: float = 5.0  # [Hz]
    chirp_T: float = 6.0  # [s]
    multisine_freqs: tuple[float, ...] = (0.5, 1.0, 2.0, 3.5)  # [Hz]
    ident_freqs: tuple[float, ...] = (0.5, 2.0, 15.0)  # identification profile: sine frequencies [Hz] ...
    ident_amplitudes: tuple[float, ...] = (0.018, 0.002, 0.0003)  # ... and their amplitudes [m]

    def __post_init__(self) -> None:
        if self.profile not in ENUMS["profile"]:
            raise ValueError(f"unknown reference profile '{self.profile}'")
        if self.step_rise <= 0.0 or self.chirp_T <= 0.0:
            raise ValueError("step_rise and chirp_T must be > 0")
        if len(self.ident_freqs) != len(self.ident_amplitudes) or not self.ident_freqs:
            raise ValueError("ident_freqs and ident_amplitudes need the same, non-zero number of entries")

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> Reference:
        return cls(
            profile=str(p.get("profile", "sine")), amplitude=float(p["amplitude"]),
            frequency=float(p.get("frequency", 1.0)), step_time=float(p.get("step_time", 0.5)),
            step_rise=float(p.get("step_rise", 0.2)), chirp_f0=float(p.get("chirp_f0", 0.2)),
            chirp_f1=float(p.get("chirp_f1", 5.0)), chirp_T=float(p.get("chirp_T", 6.0)),
            multisine_freqs=tuple(float(f) for f in p.get("multisine_freqs", (0.5, 1.0, 2.0, 3.5))),
            ident_freqs=tuple(float(f) for f in p.get("ident_freqs", (0.5, 2.0, 15.0))),
            ident_amplitudes=tuple(float(a) for a in p.get("ident_amplitudes", (0.018, 0.002, 0.0003))),
        )

    def sample(self, t: float, dt: float) -> Ref:
        """The reference as the nodes see it: x, v, a at t, jerk from the accelerations at t and t + dt."""
        x, v, a, _ = self(t)
        return jerk_from_points(x, v, a, self(t + dt)[2], dt)

    def __call__(self, t: float) -> Ref:
        if self.profile == "sine":
            return _sine(self.amplitude, TWO_PI * self.frequency, t)
        if self.profile == "step":
            return _smooth_step(self.amplitude, self.step_time, self.step_rise, t)
        if self.profile == "chirp":
            return _chirp(self, t)
        if self.profile == "ident":
            return _ident(self, t)
        n = len(self.multisine_freqs)
        out = [0.0, 0.0, 0.0, 0.0]
        for f in self.multisine_freqs:
            for i, v in enumerate(_sine(self.amplitude / n, TWO_PI * f, t)):
                out[i] += v
        return out[0], out[1], out[2], out[3]


def jerk_from_points(x: float, v: float, a: float, a_next: float, dt: float) -> Ref:
    """Ref from a trajectory point and the next point's acceleration (JointTrajectory carries no jerk)."""
    return x, v, a, (a_next - a) / dt


def shift(r: Ref, tau: float) -> Ref:
    """Taylor-extrapolate a reference sample by tau seconds (exact for tau = 0)."""
    if tau == 0.0:
        return r
    x, v, a, j = r
    return (x + tau * (v + tau * (0.5 * a + tau * j / 6.0)), v + tau * (a + 0.5 * tau * j), a + tau * j, j)


def _sine(a: float, w: float, t: float) -> Ref:
    s, c = math.sin(w * t), math.cos(w * t)
    return a * s, a * w * c, -a * w * w * s, -a * w * w * w * c


def _smooth_step(a: float, t0: float, rise: float, t: float) -> Ref:
    """C3 septic smooth step from 0 to a over [t0, t0 + rise]."""
    tau = (t - t0) / rise
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return a, 0.0, 0.0, 0.0
    t2, t3 = tau * tau, tau * tau * tau
    s = t3 * tau * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    ds = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    dds = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    ddds = tau * (840.0 - 5040.0 * tau + 8400.0 * t2 - 4200.0 * t3)
    return a * s, a * ds / rise, a * dds / rise**2, a * ddds / rise**3


def _chirp(r: Reference, t: float) -> Ref:
    """Linear chirp f0 -> f1 over chirp_T, then held at f1."""
    tc = min(t, r.chirp_T)
    k = (r.chirp_f1 - r.chirp_f0) / r.chirp_T
    ph = TWO_PI * (r.chirp_f0 * tc + 0.5 * k * tc * tc) + TWO_PI * r.chirp_f1 * (t - tc)
    w = TWO_PI * (r.chirp_f0 + k * tc)
    wd = TWO_PI * k if t < r.chirp_T else 0.0
    s, c, a = math.sin(ph), math.cos(ph), r.amplitude
    return a * s, a * c * w, a * (-s * w * w + c * wd), a * (-c * w**3 - 3.0 * s * w * wd)


def _ident(r: Reference, t: float) -> Ref:
    """Identification profile: sines of ident_amplitudes at ident_freqs with Schroeder phases pi*i^2/n
    (a low crest factor: the peak velocity stays near the sum's RMS), summed.

    What each part is for (docs/identification.md): the slow large one swings the load angle r*x1 over
    more than a radian (m_L and r apart, not only their product) and reverses the velocity (friction);
    the middle one adds velocity (the flow gain, b); the fast small one acceleration (m)."""
    out = [0.0, 0.0, 0.0, 0.0]
    n = len(r.ident_freqs)
    for i, (f, a) in enumerate(zip(r.ident_freqs, r.ident_amplitudes)):
        ph = math.pi * i * i / n
        w = TWO_PI * f
        s, c = math.sin(w * t + ph) - math.sin(ph), math.cos(w * t + ph)
        out[0] += a * s  # starts at x1d = 0
        out[1] += a * w * c
        out[2] -= a * w * w * math.sin(w * t + ph)
        out[3] -= a * w * w * w * c
    return out[0], out[1], out[2], out[3]


SPACING_TOL_S = 1e-6  # trajectory points must be evenly spaced to within this [s]


class Trajectory:
    """Reference points at t0 + i*dt (one JointTrajectory message), sampled at any time inside them."""

    def __init__(self, t0_ns: int, dt: float, x: list[float], v: list[float], a: list[float]) -> None:
        if not len(x) == len(v) == len(a) >= 2:
            raise ValueError("a trajectory needs >= 2 points with position, velocity and acceleration")
        self.t0_ns, self.dt, self.x, self.v, self.a = t0_ns, dt, x, v, a
        self.t_end_ns = t0_ns + round((len(x) - 1) * dt * 1e9)  # last point [ns]

    @classmethod
    def from_msg(cls, msg: Any, dt: float | None = None, tol: float = SPACING_TOL_S) -> Trajectory:
        """From a trajectory_msgs/JointTrajectory (duck-typed: no ROS import here); see `from_points`."""
        pts = msg.points
        return cls.from_points(stamp_ns(msg.header.stamp), [stamp_ns(p.time_from_start) for p in pts],
                               [p.positions[0] for p in pts], [p.velocities[0] for p in pts],
                               [p.accelerations[0] for p in pts], dt, tol)

    @classmethod
    def from_points(cls, stamp_ns: int, tfs_ns: list[int], x: list[float], v: list[float], a: list[float],
                    dt: float | None = None, tol: float = SPACING_TOL_S) -> Trajectory:
        """From a message's stamp and its points' time_from_start [ns] and x1d, x1d', x1d''.

        Points must be evenly spaced, `dt` apart if given (else the spacing of the first two);
        raises ValueError (or IndexError for missing fields) otherwise.
        """
        if len(tfs_ns) < 2:
            raise ValueError("a trajectory needs >= 2 points")
        step = (tfs_ns[1] - tfs_ns[0]) * 1e-9 if dt is None else dt
        if step <= 0.0 or abs((tfs_ns[-1] - tfs_ns[0]) * 1e-9 - (len(tfs_ns) - 1) * step) > tol:
            raise ValueError("trajectory points are not evenly spaced at the loop period")
        return cls(stamp_ns + tfs_ns[0], step, x, v, a)

    def sample(self, t_ns: int) -> Ref | None:
        """x1d and derivatives at t_ns in [first point, last point): from the point at or before t_ns,
        with the jerk from its successor's acceleration; None outside (the last point only gives a jerk,
        so one sample is never taken from two different messages)."""
        if t_ns < self.t0_ns or t_ns >= self.t_end_ns:
            return None
        tau = (t_ns - self.t0_ns) * 1e-9
        i = min(int(tau / self.dt + 1e-9), len(self.x) - 2)
        r = jerk_from_points(self.x[i], self.v[i], self.a[i], self.a[i + 1], self.dt)
        rest = tau - i * self.dt
        return r if rest < 1e-12 else shift(r, rest)


class TrajectoryHistory:
    """The latest reference trajectory and the ones before it for `keep_s` [s]: a state sampled before the latest
    one starts (answered late, a backlog after a stall) is served by the newest older one that reaches it."""

    def __init__(self, keep_s: float) -> None:
        self.keep_ns = int(1e9 * keep_s)
        self.latest: Trajectory | None = None
        self.older: deque[Trajectory] = deque()  # oldest first

    def add(self, traj: Trajectory) -> None:
        """A new message; one with the latest's start (resent) replaces it."""
        if self.latest is not None and traj.t0_ns != self.latest.t0_ns:
            self.older.append(self.latest)
            keep_from = traj.t0_ns - self.keep_ns
            while self.older and self.older[0].t_end_ns < keep_from:
                self.older.popleft()
        self.latest = traj

    def sample(self, t_ns: int) -> Ref | None:
        """The reference at t_ns from the latest trajectory, else from the newest older one that reaches it."""
        if self.latest is None:
            return None
        r = self.latest.sample(t_ns)
        if r is None and t_ns < self.latest.t0_ns:
            for traj in reversed(self.older):
                r = traj.sample(t_ns)
                if r is not None:
                    break
        return r
