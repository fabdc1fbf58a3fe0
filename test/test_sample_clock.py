"""The recovered sample instants of a periodic sender (canbus/sample_clock.py), on synthetic arrivals:
each case knows the true sample times, so the stamps are checked against them, not against a rate."""
from __future__ import annotations

import math
import random

import pytest

from eha_control.canbus.sample_clock import SampleClock

P = 1e-3  # sender period [s]


def clock(window: int = 100, resync: float = 0.008) -> SampleClock:
    return SampleClock(P, window, resync)


def test_frames_on_time_keep_their_arrival() -> None:
    c = clock()
    for k in range(100):
        assert c.update(5.0 + k * P) == pytest.approx(5.0 + k * P, abs=1e-12)


def test_a_late_frame_and_the_bunch_after_it_keep_their_sample_times() -> None:
    """Frame 10 arrives 2.5 ms late, frames 11 and 12 right behind it (a stalled sender catching up): every
    stamp is its sample's time, where the arrival stamp was off by the whole delay."""
    c = clock()
    truth = [k * P for k in range(20)]
    arrival = list(truth)
    arrival[10] += 2.5e-3
    arrival[11] = arrival[10] + 50e-6
    arrival[12] = arrival[10] + 100e-6
    stamps = [c.update(a) for a in arrival]
    for k in range(20):
        delay = arrival[k] - truth[k]
        assert stamps[k] == pytest.approx(truth[k], abs=1e-12), (k, delay)
    assert abs(arrival[10] - truth[10]) == pytest.approx(2.5e-3)  # what an arrival stamp would have said
    assert c.resyncs == 0


def test_positive_jitter_is_filtered_to_the_lower_envelope() -> None:
    """Delays of 20-300 us at random (never early): once a window has passed, the stamps are the truth + the
    window's smallest delay (within 3 us of the 20 us floor: 100 uniform draws over 280 us), where the
    arrivals spread over 280 us."""
    rng = random.Random(3)
    c = clock()
    errs = []
    for k in range(5000):
        t = k * P
        s = c.update(t + 20e-6 + rng.uniform(0.0, 280e-6))
        if k > 100:
            errs.append(s - t)
    assert min(errs) >= 20e-6 - 1e-9
    assert max(errs) - 20e-6 < 15e-6  # P(min of 100 draws > 15 us) = (1 - 15/280)^100 = 0.4 %, per window


@pytest.mark.parametrize("ppm", [-200.0, 200.0])
def test_a_sender_clock_off_nominal_is_followed(ppm: float) -> None:
    """A sender 200 ppm fast or slow: the stamps follow its frames within rate x window x period (20 us)."""
    c = clock()
    period = P * (1.0 + ppm * 1e-6)
    lag = []
    for k in range(20000):
        t = k * period
        lag.append(t - c.update(t))
    assert max(abs(x) for x in lag[-1000:]) <= abs(ppm) * 1e-6 * 100 * period + 1e-9
    assert c.resyncs == 0


def test_lost_frames_count_their_periods() -> None:
    c = clock()
    c.update(0.0)
    assert c.update(4e-3 + 100e-6, steps=4) == pytest.approx(4e-3)  # 3 lost: the frame is on the grid at 4 ms


def test_a_frame_far_behind_the_grid_restarts_it() -> None:
    """An outage with a counter wrap (steps wrong by 16) or a long stall: the stamp is the arrival again."""
    c = clock()
    c.update(0.0)
    assert c.update(17e-3, steps=1) == 17e-3
    assert c.resyncs == 1
    c.reset()
    assert c.update(50e-3) == 50e-3 and c.resyncs == 1


def test_mean_delay_and_bad_settings() -> None:
    c = clock()
    assert math.isnan(c.mean_delay)
    c.update(0.0)
    c.update(2e-3 + 1e-4, steps=2)
    assert c.mean_delay == pytest.approx(0.5e-4)
    for bad in ((0.0, 0.01, 0.008), (P, 0, 0.008), (P, 100, 0.0), (P, 100, math.nan)):
        with pytest.raises(ValueError):
            SampleClock(*bad)
