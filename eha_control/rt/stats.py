"""Loop timing statistics (ROS-free): periods, compute times, overruns, percentiles.

Diagnostics use a short rolling window (cheap to sort at 1 Hz, inside a realtime loop); lifetime
figures for the end-of-run summary come from fixed-memory histograms, so a node can run for days.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

DIAG_WINDOW = 1000  # samples in the rolling window (1 s at 1 kHz)
HIST_BIN_S = 1.0e-6  # lifetime histogram bin width [s]
HIST_MAX_S = 0.1  # values above this land in the last bin (the exact maximum is kept) [s]
HIST_FOLD = 1000  # values appended before they are binned into the histogram's counts


def percentile(vals: Sequence[float], q: float) -> float:
    """Linear-interpolated percentile of `vals` (q in [0, 100]; numpy's default method); NaN when empty."""
    if len(vals) == 0:
        return math.nan
    return sorted_percentile(sorted(vals), q)


class Histogram:
    """Fixed-bin histogram of non-negative durations [s]: percentiles to within one bin.

    `add` only appends (a list append, cheaper per sample than indexing a numpy array); the values are
    binned into the numpy counts `HIST_FOLD` at a time, and before any percentile.
    """

    def __init__(self, bin_width: float = HIST_BIN_S, max_value: float = HIST_MAX_S) -> None:
        self.bin = bin_width
        self._bins = np.zeros(int(max_value / bin_width) + 1, np.int64)
        self._pending: list[float] = []
        self.count = 0
        self.max = -math.inf

    def add(self, v: float) -> None:
        if not math.isfinite(v):
            return
        self._pending.append(v)
        self.count += 1
        if v > self.max:
            self.max = v
        if len(self._pending) >= HIST_FOLD:
            self._fold()

    def _fold(self) -> None:
        """Bin the pending values (negative ones in the first bin, those above the range in the last)."""
        if self._pending:
            top = len(self._bins) - 1
            v = np.minimum(np.asarray(self._pending), (top + 1) * self.bin)  # no integer overflow below
            np.add.at(self._bins, np.clip((v / self.bin).astype(np.int64), 0, top), 1)
            self._pending.clear()

    @property
    def bins(self) -> np.ndarray:
        """The counts per bin (bin i: [i, i + 1) bin widths; the last also holds everything above)."""
        self._fold()
        return self._bins

    def percentile(self, q: float) -> float:
        """Value below which q % of the samples lie (bin centre; the maximum for q = 100)."""
        if self.count == 0:
            return math.nan
        if q >= 100.0:
            return self.max
        cum = np.cumsum(self.bins)
        i = int(np.searchsorted(cum, q / 100.0 * self.count, side="right"))  # first bin whose count passes it
        if i >= len(cum):
            return self.max
        return min((i + 0.5) * self.bin, self.max)


def summarize(window: deque[float], hist: Histogram, lifetime: bool, prefix: str, scale: float) -> dict[str, float]:
    """p50/p99/max of a window (or the lifetime histogram), scaled (1e3: ms, 1e6: us)."""
    if lifetime:
        return {f"{prefix}_p50": scale * hist.percentile(50), f"{prefix}_p99": scale * hist.percentile(99),
                f"{prefix}_max": scale * hist.max if hist.count else math.nan}
    if not window:
        return {f"{prefix}_p50": math.nan, f"{prefix}_p99": math.nan, f"{prefix}_max": math.nan}
    a = sorted(window)
    return {f"{prefix}_p50": scale * sorted_percentile(a, 50), f"{prefix}_p99": scale * sorted_percentile(a, 99),
            f"{prefix}_max": scale * a[-1]}


def sorted_percentile(a: Sequence[float], q: float) -> float:
    """`percentile` of an already sorted, non-empty sequence, in plain Python: numpy's linear method step by
    step (virtual index, then its lerp), so the same value. Why not numpy: a member's 1 Hz diagnostics run on
    the 1 kHz chain's thread, and np.percentile's fixed cost per call (~0.2 ms here, with the deque's
    conversion) made the bridge's snapshot 1.2 ms."""
    n = len(a)
    qf = q / 100.0
    vi = (n - 1) * qf  # numpy's virtual index of the linear method
    lo = min(max(math.floor(vi), 0), n - 1)
    hi = min(lo + 1, n - 1)
    t = vi - math.floor(vi)
    x, y = float(a[lo]), float(a[hi])
    d = y - x
    return y - d * (1.0 - t) if t >= 0.5 else x + d * t


class Samples:
    """A timing quantity (latency, sample age...): rolling window + lifetime histogram."""

    def __init__(self) -> None:
        self.window: deque[float] = deque(maxlen=DIAG_WINDOW)
        self.hist = Histogram()

    def add(self, v: float) -> None:
        self.window.append(v)
        self.hist.add(v)

    def summary(self, name: str, lifetime: bool = False) -> dict[str, float]:
        """`{name}_p50_ms`, `{name}_p99_ms`, `{name}_max_ms`, `{name}_count`."""
        out = summarize(self.window, self.hist, lifetime, name, 1e3)
        out = {f"{k}_ms": v for k, v in out.items()}
        out[f"{name}_count"] = float(self.hist.count)
        return out


class LoopStats:
    """Loop periods and compute times [s]: rolling window for diagnostics, histograms for the lifetime."""

    def __init__(self, nominal_period: float, window: int = DIAG_WINDOW) -> None:
        self.nominal = nominal_period
        self.periods: deque[float] = deque(maxlen=window)
        self.computes: deque[float] = deque(maxlen=window)
        self.period_hist = Histogram()
        self.compute_hist = Histogram()
        self.count = 0
        self.overruns = 0  # periods longer than 1.5 nominal
        self._last: float | None = None
        self._first: float | None = None

    def tick(self, now: float, compute: float = 0.0) -> None:
        """Record one loop iteration that started at `now` and computed for `compute` seconds."""
        if self._last is not None:
            p = now - self._last
            self.periods.append(p)
            self.period_hist.add(p)
            if p > 1.5 * self.nominal:
                self.overruns += 1
        else:
            self._first = now
        self._last = now
        self.computes.append(compute)
        self.compute_hist.add(compute)
        self.count += 1

    def summary(self, lifetime: bool = False) -> dict[str, float]:
        span = (self._last - self._first) if (self._last is not None and self._first is not None) else 0.0
        per = summarize(self.periods, self.period_hist, lifetime, "period", 1e3)
        comp = summarize(self.computes, self.compute_hist, lifetime, "compute", 1e6)
        return {
            "count": float(self.count),
            "rate_hz": (self.count - 1) / span if span > 0 else math.nan,
            "period_p50_ms": per["period_p50"], "period_p99_ms": per["period_p99"],
            "period_max_ms": per["period_max"],
            "compute_p50_us": comp["compute_p50"], "compute_p99_us": comp["compute_p99"],
            "overruns": float(self.overruns),
        }
