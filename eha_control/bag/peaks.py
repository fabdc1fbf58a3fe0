"""Tracking-error peaks of a run and the timing events that coincide with them (ROS-free, numpy).

A realtime run's worst errors are often not the control law's: a sample that came late, a burst of
samples after a stall, or a period in which the valve got 0 mA (its watchdog, a stale input) move the
piston off the reference for tens of milliseconds. `error_peaks` finds the largest peaks of |x1d - x1|
(at least `separation_s` apart) and, for each, looks back `lookback_s` for:
- the longest interval between the states' receptions (a gap: the sensor frames arrived late, or not at all;
  stamps are sample instants and show no gap for a late frame),
- the longest delay from a state's stamp to its reception by the recorder (it arrived or was processed late),
- periods in which the applied current was exactly 0 mA (the valve's watchdog or a stale input).
A peak with any of them beyond its bound is attributed to timing, else to control.
"""
from __future__ import annotations

from typing import Any

import numpy as np

GAP_FACTOR = 1.5  # a state interval longer than this many nominal periods is a gap
LAG_FACTOR = 3.0  # a state received by the recorder later than this many periods after its stamp was late
LOOKBACK_S = 0.1  # timing events up to this long before a peak count for it (the recovery lasts tens of ms) [s]
AFTER_S = 0.002  # ... and this long after it [s]
SEPARATION_S = 0.1  # peaks at least this far apart [s]


def error_peaks(err_t: np.ndarray, err: np.ndarray, st_t: np.ndarray, st_lag_ms: np.ndarray, ua_t: np.ndarray,
                ua: np.ndarray, window: tuple[float, float], nominal_ms: float, n: int = 5) -> list[dict[str, Any]]:
    """The `n` largest |err| peaks in `window` (times [s] from the first state; st_t each state's reception
    (its stamp in lockstep); err [m]; st_lag_ms the recorder's reception delay of each state after its stamp
    [ms], NaN where unknown; ua the applied current [mA])."""
    sel = (err_t >= window[0]) & (err_t <= window[1])
    t, e = err_t[sel], np.abs(err[sel])
    out: list[dict[str, Any]] = []
    taken: list[float] = []
    for i in np.argsort(-e, kind="stable"):
        if len(out) >= n:
            break
        if any(abs(t[i] - tp) < SEPARATION_S for tp in taken):
            continue
        taken.append(float(t[i]))
        out.append({"t_s": float(t[i]), "err_mm": 1e3 * float(err[sel][i]),
                    **events(float(t[i]), st_t, st_lag_ms, ua_t, ua, nominal_ms)})
    return out


def events(tp: float, st_t: np.ndarray, st_lag_ms: np.ndarray, ua_t: np.ndarray, ua: np.ndarray,
           nominal_ms: float) -> dict[str, Any]:
    """Timing events in [tp - LOOKBACK_S, tp + AFTER_S] and the peak's attribution."""
    lo, hi = tp - LOOKBACK_S, tp + AFTER_S
    k = np.nonzero((st_t >= lo) & (st_t <= hi))[0]
    gaps = np.diff(st_t[max(k[0] - 1, 0):k[-1] + 1]) * 1e3 if len(k) else np.array([])
    lags = st_lag_ms[k] if len(k) else np.array([])
    lags = lags[np.isfinite(lags)]
    zero = int(np.sum((ua_t >= lo) & (ua_t <= hi) & (ua == 0.0)))
    gap = float(gaps.max()) if len(gaps) else float("nan")
    lag = float(lags.max()) if len(lags) else float("nan")
    causes = []
    if gap > GAP_FACTOR * nominal_ms:
        causes.append(f"state gap {gap:.1f} ms")
    if lag > LAG_FACTOR * nominal_ms:
        causes.append(f"state processed {lag:.1f} ms late")
    if zero:
        causes.append(f"{zero} periods at 0 mA")
    return {"max_state_gap_ms": gap, "max_processing_lag_ms": lag, "zero_current_periods": zero,
            "cause": "timing: " + ", ".join(causes) if causes else "control"}


def timing_share(peaks: list[dict[str, Any]]) -> str:
    """'k of n' peaks attributed to timing."""
    k = sum(p["cause"].startswith("timing") for p in peaks)
    return f"{k} of {len(peaks)}"
