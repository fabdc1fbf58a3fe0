"""rt/stats: percentiles of a window, the lifetime histogram's counts and percentiles, loop statistics."""
from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from eha_control.rt.stats import HIST_BIN_S, HIST_FOLD, HIST_MAX_S, Histogram, LoopStats, percentile, summarize

DATA = [0.0, 1.0, 2.0, 3.0, 10.0]  # known data: linear interpolation between order statistics


@pytest.mark.parametrize("q", [0.0, 10.0, 25.0, 50.0, 62.5, 99.0, 100.0])
def test_percentile_is_numpys_linear_one(q):
    assert percentile(DATA, q) == np.percentile(DATA, q)


def test_percentile_on_known_data_and_edges():
    assert percentile(DATA, 50) == 2.0
    assert percentile(DATA, 87.5) == pytest.approx(3.0 + 0.5 * 7.0)  # position 3.5 of 0..4
    assert percentile([4.0], 99) == 4.0
    assert math.isnan(percentile([], 50))
    assert percentile(deque([3.0, 1.0, 2.0]), 50) == 2.0  # a rolling window, unsorted


def test_histogram_counts_each_value_in_its_bin():
    h = Histogram(bin_width=1e-3, max_value=0.01)  # 11 bins of 1 ms
    vals = [0.0, 0.0004, 0.0015, 0.0015, 0.0099, 0.5, -0.002, math.nan, math.inf]
    for v in vals:
        h.add(v)
    assert h.count == 7  # NaN and inf are not samples
    # 0, 0.4 ms and the negative one in the first bin, 0.5 s (above the range) in the last
    assert h.bins.tolist() == [3, 2, 0, 0, 0, 0, 0, 0, 0, 1, 1]
    assert h.max == 0.5


def test_histogram_counts_across_folds():
    """More values than one fold: every value is counted once, in numpy's own bin for it."""
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 2e-3, 3 * HIST_FOLD + 17)
    h = Histogram()
    for x in v:
        h.add(float(x))
    ref, _ = np.histogram(v, bins=len(h.bins), range=(0.0, len(h.bins) * h.bin))
    assert h.count == len(v) and int(h.bins.sum()) == len(v)
    assert h.bins.tolist() == ref.tolist()


@pytest.mark.parametrize("q", [1.0, 50.0, 90.0, 99.0])
def test_histogram_percentile_is_the_bin_of_the_sample_passing_q(q):
    """The centre of the bin holding the first sample above q % of the count: within half a bin of it."""
    rng = np.random.default_rng(7)
    v = rng.exponential(3e-4, 5000)
    h = Histogram()
    for x in v:
        h.add(float(x))
    assert abs(h.percentile(q) - np.sort(v)[int(q / 100 * len(v))]) <= 0.5 * h.bin * (1 + 1e-9)
    assert h.percentile(100) == v.max()


def test_histogram_edge_cases():
    h = Histogram()
    assert math.isnan(h.percentile(50)) and h.count == 0
    h.add(0.2)  # above the range: the last bin (its centre), the exact maximum kept
    assert h.percentile(50) == pytest.approx(HIST_MAX_S + 0.5 * HIST_BIN_S) and h.percentile(100) == 0.2
    one = Histogram()
    one.add(2.5e-6)
    assert one.percentile(0) == pytest.approx(2.5e-6)  # the bin centre, capped at the maximum
    assert one.percentile(99) == pytest.approx(2.5e-6)


def test_summarize_window_and_lifetime():
    h = Histogram()
    w: deque[float] = deque()
    for x in (1e-3, 2e-3, 3e-3):
        h.add(x)
        w.append(x)
    win = summarize(w, h, False, "p", 1e3)
    assert win == {"p_p50": pytest.approx(2.0), "p_p99": pytest.approx(2.98), "p_max": pytest.approx(3.0)}
    life = summarize(w, h, True, "p", 1e3)
    assert life["p_p50"] == pytest.approx(2.0005) and life["p_max"] == pytest.approx(3.0)
    empty = summarize(deque(), Histogram(), False, "p", 1e3)
    assert all(math.isnan(v) for v in empty.values())


def test_loop_stats_counts_overruns_and_rate():
    s = LoopStats(1e-3)
    t = 0.0
    for p in [1e-3] * 9 + [2e-3]:  # one period over 1.5 nominal
        s.tick(t, 1e-5)
        t += p
    s.tick(t, 1e-5)
    out = s.summary(lifetime=True)
    assert out["count"] == 11 and out["overruns"] == 1
    assert out["rate_hz"] == pytest.approx(10 / 0.011)
    assert out["period_max_ms"] == pytest.approx(2.0)


def test_sorted_percentile_is_numpys_linear_percentile_bit_for_bit() -> None:
    """The diagnostics' plain-Python percentile (cheap on the 1 kHz chain's thread) gives numpy's value exactly."""
    import random

    import numpy as np

    from eha_control.rt.stats import sorted_percentile

    rng = random.Random(7)
    for n in (1, 2, 3, 10, 1000):
        for _ in range(50):
            v = sorted(rng.random() * 10 ** rng.randint(-6, 2) for _ in range(n))
            for q in (0, 1, 25, 50, 90, 99, 99.9, 100):
                assert sorted_percentile(v, q) == float(np.percentile(v, q))
