"""Flow-gain adaptation (control/flow_adaptation.py) in the offline closed loop and the controller core."""
import math

import pytest

from eha_control.config import load_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.flow_adaptation import FlowAdaptation, filter_coefficient
from eha_control.control.paper_cases import case_params
from eha_sim.simulate import metrics, simulate

BASE = case_params("4", load_params())


def _run(plant: dict | None = None, ctl: dict | None = None, ref: dict | None = None, duration: float = 6.0):
    p = {k: dict(v) for k, v in BASE.items()}
    for k, f in (plant or {}).items():
        p["plant_node"][k] = p["plant_node"][k] * f
    p["controller_node"].update(ctl or {})
    p["reference_node"].update(ref or {})
    tr = simulate(p, duration)
    return tr, metrics(tr)


def test_converges_to_the_valves_flow_gain():
    """gamma x0.8 is a flow gain x0.8; alpha x0.8 with gamma x1.15 needs 1.15/0.8 = 1.4375 of the model's
    flow per unit of velocity: theta_hat ends there, and tracking is back to the nominal order."""
    tr, m = _run({"gamma": 0.8})
    assert tr.theta_hat[-1] == pytest.approx(0.8, rel=0.01)
    assert m["rms_err_mm"] < 0.002
    tr, m = _run({"alpha": 0.8, "gamma": 1.15})
    assert tr.theta_hat[-1] == pytest.approx(1.15 / 0.8, rel=0.01)
    assert m["rms_err_mm"] < 0.002


def test_nominal_unchanged():
    tr, m = _run()
    assert max(abs(t - 1.0) for t in tr.theta_hat) < 0.01
    assert m["rms_err_mm"] <= 0.0006


def test_stays_within_its_bounds():
    tr, _ = _run({"gamma": 0.8}, {"theta_min": 0.9})
    assert min(tr.theta_hat) == 0.9  # projected onto the bound, never below
    assert all(0.9 <= t <= 2.0 for t in tr.theta_hat)


STEP = {"profile": "step", "step_time": 0.5, "step_rise": 0.2}


def test_constant_reference_does_not_drift():
    """A smoothed step, then the piston holds: only the leakage flow beta*x3 is commanded, about 1 % of
    alpha*adapt_v_min: the dead zone holds theta_hat (without it, 1e-3/s of drift was measured)."""
    tr, _ = _run(ref=STEP, duration=4.0)
    # exact model: the step itself moves theta_hat by 1e-4 (measured; the sampled balance's equation error
    # during the acceleration; 0.0021 with the velocity trapezoid in place of the displacement), the hold by nothing
    assert max(abs(th - 1.0) for th in tr.theta_hat) < 0.005
    held = [th for t, th in zip(tr.t, tr.theta_hat) if t >= 1.5]
    assert len(set(held)) == 1
    tr, _ = _run({"gamma": 0.8}, ref=STEP, duration=4.0)
    held = [th for t, th in zip(tr.t, tr.theta_hat) if t >= 1.5]
    assert len(set(held)) == 1 and 0.8 < held[0] < 1.0  # learnt during the step, held since


def _controller(**ctl) -> TrackingController:
    cp = {**BASE["controller_node"], **ctl}
    model, gains, _ = controller_gains(cp, 1e-3)
    return TrackingController(model, gains, 1e-3)


def test_held_while_saturated():
    """A reference far beyond the valve: every command saturates, none teaches (the valve did not get it)."""
    ctl = _controller()
    for _ in range(50):
        ctl.step((0.0, 5.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        assert ctl.saturated
    assert ctl.theta_hat == 1.0 and ctl.flow.updates == 0 and ctl.flow.held == 50


def test_held_at_rest_and_every_period_counted():
    """At rest the model flow is below w_min: no period teaches, and each is counted as held (the diagnostics'
    updates + held is the number of periods)."""
    ctl = _controller()
    for _ in range(40):
        ctl.step((0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        assert not ctl.saturated
    assert ctl.theta_hat == 1.0 and ctl.flow.updates == 0 and ctl.flow.held == 40


def test_held_after_a_stale_sample():
    """The node sent 0 mA instead of a step (idle): the next sample has no command to pair with."""
    ctl = _controller(adapt_v_min=1e-6)  # no dead zone for these few samples (the filter starts at 0)
    ref = (0.0, 0.01, 0.0, 0.0)
    ctl.step(ref, 0.0, 0.0, 0.0, 0.0)
    ctl.step(ref, 1e-5, 0.008, 1e4, 0.0)
    assert ctl.flow.updates == 1
    ctl.idle()
    before = ctl.theta_hat
    ctl.step(ref, 2e-5, 0.02, 2e4, 0.0)
    assert ctl.flow.updates == 1 and ctl.theta_hat == before
    ctl.step(ref, 3e-5, 0.02, 2e4, 0.0)
    assert ctl.flow.updates == 2


def test_off_is_the_law_without_it():
    """adapt false: theta_hat stays 1 and the currents are those of the law without adaptation."""
    tr, m = _run({"gamma": 0.8}, {"adapt": False})
    assert set(tr.theta_hat) == {1.0}
    assert m["rms_err_mm"] > 0.005  # the flow error the adaptation removes (0.011 mm measured)


def test_invalid_bounds_rejected():
    for bad in ({"theta_min": 1.2}, {"theta_max": 0.9}, {"theta_min": 0.0}):
        with pytest.raises(ValueError, match="theta_min"):
            _controller(**bad)
    assert math.isfinite(_controller().theta_hat)


def test_learns_from_compression_flow_alone():
    """A blocked piston (x2 = 0): all of the valve's flow compresses the oil, x3' + beta*x3 = theta*w.
    theta_hat learns theta = 0.7 from the x3' term of the balance alone (on the tracking references the
    alpha*x2 term is ~200x larger and would hide an error in it). x3 is the exact response to each held w;
    theta_hat measured 3.3e-6 relative off after 3 s: the 0.1 % bound is 300x that."""
    cp = load_params()["controller_node"]
    alpha, beta, dt, theta = float(cp["alpha"]), float(cp["beta"]), 1e-3, 0.7
    w_min = alpha * float(cp["adapt_v_min"])
    est = FlowAdaptation()
    c = filter_coefficient(float(cp["adapt_filter_hz"]), dt)
    decay = math.exp(-beta * dt)
    x3 = 0.0
    for k in range(3000):
        w = 5.0 * w_min * math.sin(2 * math.pi * 2.0 * k * dt)  # 2 Hz, 5x the dead zone [Pa/s]
        est.observe(0.0, x3, alpha, beta, dt, c, float(cp["adapt_rate"]), w_min, float(cp["theta_min"]),
                    float(cp["theta_max"]), True)
        est.commanded(0.0, x3, w, 1.0, True)  # c: unused, the null bias is held (rate_0 = 0)
        x3 = decay * x3 + (1.0 - decay) / beta * theta * w  # the plant over the period, w held
    assert est.theta_hat == pytest.approx(theta, rel=1e-3)


def _run_null(i0: float, ref: dict | None = None, duration: float = 6.0):
    p = {k: dict(v) for k, v in BASE.items()}
    p["plant_node"]["valve_null"] = i0
    p["reference_node"].update(ref or {})
    tr = simulate(p, duration)
    return tr, metrics(tr)


@pytest.mark.parametrize("i0", [0.3, -0.3])
def test_null_bias_estimate_converges_to_the_valves(i0):
    """A valve with a null bias i0 (no flow at u = i0): i0_hat converges to it at null_rate (2 /s: within
    e^-8 of the start after 4 s), and theta_hat is not misled (without i0_hat it swung 0.87-1.14 on the
    1 Hz sine); tracking is the nominal order. Measured: i0_hat 0.3000 / -0.2999 mA at 6 s, theta_hat
    within 0.5 % of 1 over 2-6 s, RMS 0.23 um; the bounds: a 1 % offset, 1 % of theta, the nominal test's."""
    tr, m = _run_null(i0)
    assert tr.i0_hat[-1] == pytest.approx(i0, rel=0.01)
    late = [th for t, th in zip(tr.t, tr.theta_hat) if t >= 2.0]
    assert max(abs(th - 1.0) for th in late) < 0.01
    assert m["rms_err_mm"] <= 0.0006


def test_null_bias_learnt_at_rest():
    """Holding a position after a smoothed step: the null bias is all of the flow balance's error, and
    i0_hat learns it outside theta_hat's dead zone (measured 0.29996 mA at 6 s)."""
    tr, _ = _run_null(0.3, STEP)
    assert tr.i0_hat[-1] == pytest.approx(0.3, rel=0.01)


def test_no_null_bias_on_the_exact_plant():
    """Plant = model: i0_hat stays at the balance's equation error (measured at most 2.1e-4 mA on the sine,
    1.3e-4 mA with a step, during its motion); 0.005 mA is 20x that and 1.7 % of the 0.3 mA of a rig's valve."""
    for ref in (None, STEP):
        tr, _ = _run_null(0.0, ref)
        assert max(abs(v) for v in tr.i0_hat) < 0.005


def test_null_rate_zero_holds_i0_hat():
    """null_rate 0: i0_hat stays 0 and the law is the one without it."""
    p = {k: dict(v) for k, v in BASE.items()}
    p["plant_node"]["valve_null"] = 0.3
    p["controller_node"]["null_rate"] = 0.0
    tr = simulate(p, 1.0)
    assert set(tr.i0_hat) == {0.0}
