"""The bridge's velocity estimator and TX phase (canbus/bridge.py `VelocityEstimator`, `phase_error`;
pure): exact on ramps and parabolas over lost samples, the sine error and quantization noise."""
from __future__ import annotations

import math
import random

import pytest

from eha_control.canbus.bridge import VelocityEstimator, phase_error

DT = 1e-3


# ----- VelocityEstimator (pure) -----------------------------------------------------------------
def test_estimator_exact_on_ramp_and_parabola_with_lost_samples() -> None:
    est = VelocityEstimator(100.0, DT)
    a, v0 = 0.3, 0.02
    k = 0
    for i in range(400):
        steps = 3 if i % 50 == 7 else 1  # now and then two samples lost
        k += steps
        t = k * DT
        v = est.update(v0 * t + 0.5 * a * t * t, steps)
    assert v == pytest.approx(v0 + a * t, abs=1e-9)  # type 2: no error on a constant acceleration


def test_estimator_sine_error_and_quantization_noise() -> None:
    """1 Hz, 8 mm reference: error ~ (f/fn)^2 of the 50 mm/s peak; 0.1 um quantization noise small."""
    fn, w, amp = 100.0, 2 * math.pi, 0.008
    est = VelocityEstimator(fn, DT)
    err = []
    for k in range(3000):
        v = est.update(amp * math.sin(w * k * DT))
        if k > 1000:
            err.append(v - amp * w * math.cos(w * k * DT))
    assert max(map(abs, err)) < 2.0 * (1.0 / fn) ** 2 * amp * w  # measured 5.5e-6 m/s
    est, rng, q = VelocityEstimator(fn, DT), random.Random(3), 1e-7
    vs = [est.update(q * round(rng.uniform(-5, 5))) for _ in range(20000)][500:]
    assert math.sqrt(sum(v * v for v in vs) / len(vs)) < 3e-4  # noise of +-5 LSB jitter; << 50 mm/s


def test_phase_error_wraps_to_the_nearest_grid_point() -> None:
    T = 1e-3
    assert phase_error(10.0003, 10.0, T) == pytest.approx(3e-4)
    assert phase_error(10.0007, 10.0, T) == pytest.approx(-3e-4)  # nearer the previous grid point
    assert phase_error(12.0002, 10.0, T) == pytest.approx(2e-4)  # whole periods do not matter
    assert phase_error(9.9999, 10.0, T) == pytest.approx(-1e-4)
