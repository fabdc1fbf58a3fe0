"""ROS-free valve safety core: command watchdog, current clamp, stroke-limit safe stop, NaN rejection.

The owner registers each commanded current with `command(u, now)` and asks, once per output period,
`applied(now, x1) -> (u_applied, status)`. Rules, in this order:

1. Stroke limit: |x1| > stroke_limit latches FAULT; the output is 0 mA until `clear_fault()`.
   After a clear, until |x1| is back inside by `stroke_hysteresis` (the piston rings at the limit),
   only currents that move the piston back inward pass (positive current extends, x1 increases);
   outward ones give 0 mA (RETRACT_ONLY).
   With a stroke limit set, an unknown position (x1 None: no or stale encoder) gives 0 mA (NO_POSITION).
2. Watchdog: no accepted command yet (NO_COMMAND) or none newer than `watchdog_timeout` (WATCHDOG)
   gives 0 mA.
3. Current clamp to +-current_limit (CURRENT_LIMIT).

Non-finite commands are rejected (counted, never stored), so they also do not feed the watchdog.
`now` is any monotonic clock in seconds, the same for `command` and `applied`. `command` and
`applied` may run on different threads: the command is stored as one tuple (atomic under the GIL).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class GuardStatus(enum.IntFlag):
    """Why the applied current differs from the command (0 = passed unchanged)."""

    OK = 0
    NO_COMMAND = 0x01
    WATCHDOG = 0x02
    CURRENT_LIMIT = 0x04
    FAULT = 0x08
    RETRACT_ONLY = 0x10
    NO_POSITION = 0x20


@dataclass(frozen=True)
class GuardLimits:
    """Guard settings: watchdog timeout [s], current limit [mA], stroke limit [m] (0 = no stroke check),
    and how far inside the limit [m] a cleared fault must come before the stroke check re-arms."""

    watchdog_timeout: float
    current_limit: float
    stroke_limit: float = 0.0
    stroke_hysteresis: float = 0.0

    def __post_init__(self) -> None:
        for name in ("watchdog_timeout", "current_limit", "stroke_limit", "stroke_hysteresis"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.watchdog_timeout == 0.0:
            raise ValueError("watchdog_timeout must be > 0")


class ValveGuard:
    """Watchdog, clamp and latched stroke-limit stop between a controller and a valve driver."""

    def __init__(self, limits: GuardLimits) -> None:
        self.limits = limits
        self._cmd: tuple[float, float] | None = None  # (u [mA], time [s]) of the last accepted command
        self.fault = ""  # reason of the latched fault, "" = none
        self._retract_only = False  # fault cleared, piston not yet back inside: retract only
        self.watchdog_active = False
        self.counts = {"accepted": 0, "rejected": 0, "watchdog_trips": 0, "limited": 0, "faults": 0}

    def configure(self, limits: GuardLimits) -> None:
        """Swap the limits (e.g. on a parameter update); takes effect at the next `applied`."""
        self.limits = limits

    def command(self, u: float, now: float) -> bool:
        """Register a commanded current [mA] received at `now`; False (and counted) if not finite."""
        u = float(u)
        if not math.isfinite(u):
            self.counts["rejected"] += 1
            return False
        self._cmd = (u, now)
        self.counts["accepted"] += 1
        return True

    def hold_segments(self, u: float, t0: float, t1: float) -> list[tuple[float, float]]:
        """The current `u` [mA] held from t0 to t1 [s] as the valve driver holds it: until its watchdog expires
        after the last command, 0 mA from then on, also across a stall of the process that runs this guard (a
        driver's watchdog is its own). [(current [mA], duration [s])]; empty if t1 <= t0."""
        if t1 <= t0:
            return []
        end = -math.inf if self._cmd is None else self._cmd[1] + self.limits.watchdog_timeout
        if u == 0.0 or end >= t1:
            return [(u, t1 - t0)]
        if end <= t0:
            return [(0.0, t1 - t0)]
        return [(u, end - t0), (0.0, t1 - end)]

    def clear_fault(self) -> None:
        """Clear a latched stroke-limit fault (operator action)."""
        if self.fault:
            self.fault = ""
            self._retract_only = True

    def applied(self, now: float, x1: float | None = None) -> tuple[float, GuardStatus]:
        """Current to apply now [mA] and the status bits explaining it; `x1` [m] None = unknown."""
        status = self._stroke(x1)
        if status & (GuardStatus.FAULT | GuardStatus.NO_POSITION):
            self._fresh(now)  # keep the watchdog state current
            return 0.0, status
        u, wd = self._fresh(now)
        status |= wd
        if wd:
            return 0.0, status
        if status & GuardStatus.RETRACT_ONLY and x1 is not None and u * x1 > 0.0:
            return 0.0, status
        u, lim = self._clamp(u)
        return u, status | lim

    def _stroke(self, x1: float | None) -> GuardStatus:
        lim = self.limits.stroke_limit
        if lim > 0.0 and x1 is None:
            return GuardStatus.NO_POSITION | (GuardStatus.FAULT if self.fault else GuardStatus.OK)
        if self.fault:
            return GuardStatus.FAULT
        mag = math.nan if x1 is None else abs(x1)
        finite_x1 = math.isfinite(mag)
        if self._retract_only:
            if finite_x1 and mag <= lim - self.limits.stroke_hysteresis:
                self._retract_only = False
            elif finite_x1:
                return GuardStatus.RETRACT_ONLY
        outside = lim > 0.0 and x1 is not None and (not finite_x1 or mag > lim)
        if not outside:
            return GuardStatus.OK
        self.fault = f"stroke limit: |x1| = {mag:.4g} m > {lim:.4g} m"
        self.counts["faults"] += 1
        return GuardStatus.FAULT

    def _fresh(self, now: float) -> tuple[float, GuardStatus]:
        cmd = self._cmd
        if cmd is None:
            return 0.0, GuardStatus.NO_COMMAND
        stale = now - cmd[1] > self.limits.watchdog_timeout
        if stale and not self.watchdog_active:
            self.counts["watchdog_trips"] += 1
        self.watchdog_active = stale
        return (0.0, GuardStatus.WATCHDOG) if stale else (cmd[0], GuardStatus.OK)

    def _clamp(self, u: float) -> tuple[float, GuardStatus]:
        lim = self.limits.current_limit
        if abs(u) <= lim:
            return u, GuardStatus.OK
        self.counts["limited"] += 1
        return math.copysign(lim, u), GuardStatus.CURRENT_LIMIT
