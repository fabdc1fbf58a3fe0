"""bag/peaks.py: error peaks attributed to the timing events beside them, or to control."""
from __future__ import annotations

import numpy as np

from eha_control.bag.peaks import error_peaks, timing_share


def test_a_peak_after_a_gap_and_zero_current_is_timing_one_without_is_control() -> None:
    t = np.arange(0.0, 3.0, 1e-3)
    st_t = t.copy()
    st_t = np.delete(st_t, np.arange(1495, 1502))  # 8 samples missing before t = 1.5 s: an 8 ms gap
    err = 1e-6 * np.sin(2 * np.pi * t)
    err[1510] = 4e-4  # the excursion after the gap
    err[2500] = -2e-4  # a peak with nothing around it
    lag = np.full(len(st_t), 0.3)
    ua = np.ones(len(t))
    ua[1500:1503] = 0.0  # the watchdog's 0 mA
    peaks = error_peaks(t, err, st_t, lag, t, ua, (0.5, 3.0), 1.0, n=2)
    assert [round(p["t_s"], 3) for p in peaks] == [1.51, 2.5]
    assert peaks[0]["cause"] == "timing: state gap 8.0 ms, 3 periods at 0 mA"
    assert peaks[0]["err_mm"] == 0.4 and peaks[1]["err_mm"] == -0.2
    assert peaks[1]["cause"] == "control" and peaks[1]["zero_current_periods"] == 0
    assert timing_share(peaks) == "1 of 2"


def test_late_processing_counts_and_unknown_lag_does_not() -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    err = np.zeros(len(t))
    err[600] = 1e-4
    lag = np.full(len(t), np.nan)
    assert error_peaks(t, err, t, lag, t, np.ones(len(t)), (0.0, 1.0), 1.0, n=1)[0]["cause"] == "control"
    lag[560:580] = 12.0
    p = error_peaks(t, err, t, lag, t, np.ones(len(t)), (0.0, 1.0), 1.0, n=1)[0]
    assert p["cause"] == "timing: state processed 12.0 ms late" and p["max_processing_lag_ms"] == 12.0
