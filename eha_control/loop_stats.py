"""Loop timing statistics (ROS-free): periods, compute times, overruns, percentiles."""
from __future__ import annotations

import math
from collections import deque


def percentile(sorted_vals: list[float], q: float) -> float:
    """Linear-interpolated percentile of an already sorted list (q in [0, 100])."""
    if not sorted_vals:
        return math.nan
    pos = (len(sorted_vals) - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(sorted_vals) - 1)
    return sorted_vals[lo] + (sorted_vals[hi] - sorted_vals[lo]) * (pos - lo)


class LoopStats:
    """Rolling window of loop periods and compute times [s], plus lifetime counters."""

    def __init__(self, nominal_period: float, window: int = 10000) -> None:
        self.nominal = nominal_period
        self.periods: deque[float] = deque(maxlen=window)
        self.computes: deque[float] = deque(maxlen=window)
        self.all_periods: list[float] = []
        self.count = 0
        self.overruns = 0
        self._last: float | None = None
        self._first: float | None = None

    def tick(self, now: float, compute: float = 0.0) -> None:
        """Record one loop iteration that started at `now` and computed for `compute` seconds."""
        if self._last is not None:
            p = now - self._last
            self.periods.append(p)
            self.all_periods.append(p)
            if p > 1.5 * self.nominal:
                self.overruns += 1
        else:
            self._first = now
        self._last = now
        self.computes.append(compute)
        self.count += 1

    def summary(self, lifetime: bool = False) -> dict[str, float]:
        per = sorted(self.all_periods if lifetime else self.periods)
        comp = sorted(self.computes)
        span = (self._last - self._first) if (self._last is not None and self._first is not None) else 0.0
        return {
            "count": float(self.count),
            "rate_hz": (self.count - 1) / span if span > 0 else math.nan,
            "period_p50_ms": 1e3 * percentile(per, 50),
            "period_p99_ms": 1e3 * percentile(per, 99),
            "period_max_ms": 1e3 * per[-1] if per else math.nan,
            "compute_p50_us": 1e6 * percentile(comp, 50),
            "compute_p99_us": 1e6 * percentile(comp, 99),
            "overruns": float(self.overruns),
        }
