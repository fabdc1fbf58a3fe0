"""Disturbance estimators on exactly known motions: DOB error response (Fig. 3), convergence, Friedland (36)."""
from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest

from eha_control.config import load_params
from eha_control.control.dob_response import measure_dob_response, measure_point, observer_poles, settle_time
from eha_control.control.observer import (
    DisturbanceObserver,
    FriedlandEstimator,
    error_gain_db,
    error_tf,
    error_tf_paper,
)
from eha_control.model.eha import EHAParams, sgn

FREQS_HZ = [0.3, 1.0, 3.0, 10.0, 30.0]
DT = 1e-3


@pytest.fixture(scope="module")
def params() -> dict:
    return load_params()


@pytest.fixture(scope="module")
def model(params: dict) -> EHAParams:
    """The observer's model: controller-side parameters, no disturbance."""
    return EHAParams.from_dict({**params["controller_node"], "disturbance_enabled": False})


@pytest.fixture(scope="module")
def gains(params: dict) -> tuple[float, float]:
    dob = params["dob_node"]
    return float(dob["KP"]), float(dob["KI"])


@pytest.fixture(scope="module")
def rows(model: EHAParams, gains: tuple[float, float]) -> list[dict[str, float]]:
    return measure_dob_response(model, *gains, DT, FREQS_HZ)


def test_paper_gains_in_config(gains: tuple[float, float]) -> None:
    KP, KI = gains
    assert KP == pytest.approx(10 * math.pi)
    assert KI == pytest.approx((6 * math.pi) ** 2)


def test_measured_gain_matches_derived_tf(rows: list[dict[str, float]]) -> None:
    for r in rows:
        assert abs(r["gain_db"] - r["analytic_gain_db"]) < 0.5, r
        assert r["err_db"] == pytest.approx(r["gain_db"] - r["analytic_gain_db"], abs=1e-12)  # the row's own


def test_measured_phase_close_to_derived_tf(model: EHAParams, gains: tuple[float, float],
                                            rows: list[dict[str, float]]) -> None:
    # Against d(t_k) the sampled observer adds about -jw dt/2 (half-sample lead of d_hat): up to ~11 deg
    # at 0.3 Hz where |H| ~ 0.005. Against the hold-interval mean of d it follows the derived phase.
    for r in rows:
        assert abs(r["phase_deg"] - r["analytic_phase_deg"]) < 13.0, r
    KP, KI = gains
    for r in measure_dob_response(model, KP, KI, DT, [0.3, 1.0, 3.0], reference="interval"):
        assert abs(r["phase_deg"] - r["analytic_phase_deg"]) < 2.0, r
        assert abs(r["gain_db"] - r["analytic_gain_db"]) < 0.1, r


def test_half_sample_explains_low_frequency_deviation(model: EHAParams, gains: tuple[float, float]) -> None:
    KP, KI = gains
    for f in (0.3, 1.0):
        w = 2 * math.pi * f
        h = measure_point(model, KP, KI, DT, f)
        predicted = error_tf(KP, KI, model.m, w) - 1j * w * DT / 2
        assert abs(h - predicted) < 0.05 * abs(predicted)


def test_the_measured_response_does_not_depend_on_the_models_spring_and_damper(model: EHAParams,
                                                                             gains: tuple[float, float]) -> None:
    """The measurement's load force A x3 = k x1 + b x2 cancels the model's spring and damper exactly, so the
    measured response is the same with b = 200 N s/m and k = 1e5 N/m (the configured model has both 0)."""
    KP, KI = gains
    stiff = replace(model, b=200.0, k=1e5)
    for f in (1.0, 10.0):
        h0, h1 = measure_point(model, KP, KI, DT, f), measure_point(stiff, KP, KI, DT, f)
        assert abs(h1 - h0) <= 1e-9 * abs(h0)


def test_paper_eq10_is_not_what_the_observer_does(rows: list[dict[str, float]], model: EHAParams,
                                                  gains: tuple[float, float]) -> None:
    """(10) omits the 1/m of (8): the real error TF has KP/m and KI/m (m = 0.5 here)."""
    assert model.m != 1.0
    worst = max(abs(r["gain_db"] - r["paper_gain_db"]) for r in rows)
    assert worst > 0.5
    # ... and by a wide margin where it matters: about 6 dB at 1 Hz.
    r1 = next(r for r in rows if r["f_hz"] == 1.0)
    assert abs(r1["gain_db"] - r1["paper_gain_db"]) > 5.0
    assert abs(r1["gain_db"] - r1["analytic_gain_db"]) < 0.5
    KP, KI = gains
    w = 2 * math.pi
    assert error_gain_db(error_tf(KP, KI, 1.0, w)) == pytest.approx(error_gain_db(error_tf_paper(KP, KI, w)))


def test_error_tf_poles_and_cutoff(model: EHAParams, gains: tuple[float, float]) -> None:
    KP, KI = gains
    p1, p2 = observer_poles(KP, KI, model.m)
    assert p1.real < 0 and p2.real < 0
    assert abs(p1 * p2) == pytest.approx(KI / model.m)
    assert -(p1 + p2).real == pytest.approx(KP / model.m)


def test_settle_time_is_15_time_constants_of_the_slowest_pole(model: EHAParams, gains: tuple[float, float]) -> None:
    """How long the response measurement lets the observer settle (a time, not a rate: the wall-clock cost
    of a wrong one is only seen by the timing test below)."""
    KP, KI = gains
    tau = max(-1.0 / z.real for z in observer_poles(KP, KI, model.m))  # the slowest pole's time constant [s]
    assert settle_time(KP, KI, model.m) == pytest.approx(15.0 * tau, rel=1e-12)


@pytest.mark.timing
def test_measurement_is_cheap(model: EHAParams, gains: tuple[float, float]) -> None:
    """Eight frequencies of the simulated DOB response in under 2 s: a measurement of this machine."""
    t0 = time.perf_counter()
    measure_dob_response(model, *gains, DT, [0.3, 0.5, 1.0, 2.0, 3.0, 10.0, 30.0, 100.0])
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("moving, b", [(False, None), (True, None), (True, 200.0)])
def test_dob_converges_to_constant_disturbance(model: EHAParams, gains: tuple[float, float], moving: bool,
                                               b: float | None) -> None:
    """Constant d = 150 N: held piston (A x3 = d) or free piston (x3 = 0, x2 = -d t/m); d_hat -> d in 2 s.
    The model's b is 0: a viscous 200 N s/m (the robustness variant) makes the b*x2 term count."""
    D = 150.0
    if b is not None:
        model = replace(model, b=b)
    obs = DisturbanceObserver(model, *gains)
    d_hat = 0.0
    n = round(2.0 / DT)
    for i in range(n + 1):
        t = i * DT
        if moving:
            x1, x2, x3 = -D * t * t / (2 * model.m), -D * t / model.m, 0.0
        else:
            x1, x2, x3 = 0.0, 0.0, D / model.A
        x3 += (model.k * x1 + model.b * x2) / model.A
        d_hat = obs.update(x1, x2, x3, DT)
    assert d_hat == pytest.approx(D, rel=0.01)


def test_friedland_converges_to_coulomb_friction(params: dict, model: EHAParams) -> None:
    """d = a sgn(x2), x2 = 0.05 sin(2 pi t) and A x3 = m x2' + d: d_hat -> d wherever x2 != 0."""
    dob = params["dob_node"]
    est = FriedlandEstimator(model, float(dob["Ka"]), float(dob["mu"]))
    a, V, W = 20.0, 0.05, 2 * math.pi
    worst = 0.0
    count = 0
    for i in range(round(4.0 / DT) + 1):
        t = i * DT
        x2 = V * math.sin(W * t)
        x1 = V / W * (1 - math.cos(W * t))
        d = a * sgn(x2)
        x3 = (model.m * V * W * math.cos(W * t) + model.k * x1 + model.b * x2 + d) / model.A
        d_hat = est.update(x1, x2, x3, DT)
        if t >= 2.0 and x2 != 0.0:
            worst = max(worst, abs(d_hat - d))
            count += 1
    assert count > 1500
    # measured 0.91 mN (the forward-Euler estimator's discretization at 1 kHz): 10 mN is an 11x margin. The gain
    # Ka*mu of (36) divided instead (Ka/mu, so that z no longer cancels the |x2|^mu term's derivative) gives 0.12 N;
    # the bound was 0.01*a = 0.2 N, which that passed
    assert worst < 0.01


def test_dob_tf_plot(tmp_path, model: EHAParams, gains: tuple[float, float], rows: list[dict[str, float]]) -> None:
    from eha_control.tools.plots import plot_dob_tf

    out = tmp_path / "dob_tf.png"
    plot_dob_tf(rows, *gains, model.m, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

def test_paper_eq10_at_the_integrator_frequency():
    """(10) at s = j sqrt(KI), where s^2 + KI = 0: e = s^2 / (KP s) = s / KP (the value, not only its gap to
    the observer's own transfer function)."""
    KP, KI = 2000.0, 1.0e6
    w = math.sqrt(KI)
    assert error_tf_paper(KP, KI, w) == pytest.approx(1j * w / KP, rel=1e-12)
