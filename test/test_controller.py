"""Controller design checks: Hurwitz error dynamics, the sampled closed loop, gain validation."""
import numpy as np
import pytest

from eha_control.config import load_params
from eha_control.control.controller import Gains, error_dynamics_hurwitz
from eha_control.control.design import STATE_NAMES, controller_gains, loop_matrix, poles

LITERAL = "config/paper_literal.yaml"


def _loop(params, rate: float) -> np.ndarray:
    """The sampled closed loop (plant = model, DOB left out: KP = KI = 0, so d_hat = 0), the gains as the
    controller gets them at this rate (derive_damping designs the damping for it)."""
    cp = {**params["controller_node"], "law": "nocomp", "rate_hz": rate}
    model, gains, _ = controller_gains(cp, 1.0 / rate)
    jac = loop_matrix(model, gains, 0.0, 0.0, 1.0 / rate)
    # the idle DOB's own states (they integrate, feeding nothing back) are not part of this loop
    keep = [i for i, n in enumerate(STATE_NAMES) if n not in ("x2_hat", "integ")]
    return jac[np.ix_(keep, keep)]


def _mode_growth(params, rate: float) -> float:
    """Largest real part [1/s] of the oscillatory closed-loop poles (the hydraulic mode)."""
    return max(z.real for z in poles(_loop(params, rate), 1.0 / rate) if abs(z.imag) > 1.0)


def test_default_error_dynamics_hurwitz():
    g = Gains.from_dict(load_params()["controller_node"])
    assert error_dynamics_hurwitz(g)
    am = np.array([[0, 1, 0], [0, -g.K1v, 1], [-g.K0, -g.K1, -g.K2]])
    assert np.all(np.linalg.eigvals(am).real < 0)


def test_paper_gains_hurwitz_too():
    g = Gains.from_dict(load_params(LITERAL)["controller_node"])
    assert error_dynamics_hurwitz(g)


# Decay rate [1/s] of the hydraulic mode with the damping designed for each rate (the design is
# deterministic: these are the digits `_mode_growth` gives); without the damping terms -0.13, -2.76 1/s.
MODE_DECAY = {1000.0: -17.6, 10000.0: -52.9}


@pytest.mark.parametrize("rate", [1000.0, 10000.0])
def test_sampled_design_stable(rate):
    """The hydraulic mode of the sampled closed loop decays at 1 kHz and 10 kHz at least half as fast as
    designed (measured -17.56, -52.85 1/s): a 2x margin for a neighbouring grid pair, and still 10x the
    undamped loop's -0.13, -2.76 1/s, so a lost damping term fails (the test below)."""
    assert _mode_growth(load_params(), rate) < 0.5 * MODE_DECAY[rate]


@pytest.mark.parametrize("rate", [1000.0, 10000.0])
def test_mode_decay_bound_fails_without_the_damping(rate):
    """The bound above separates the designed damping from none: with Kd3 = Kd2 = 0 the mode decays at
    -0.13 and -2.76 1/s (measured), which the old bound (< -0.2 1/s) let pass at 10 kHz."""
    p = load_params()
    p["controller_node"].update(derive_damping=False, Kd3=0.0, Kd2=0.0)
    assert _mode_growth(p, rate) > 0.5 * MODE_DECAY[rate]


def test_literal_law_unstable_at_1khz_stable_at_10khz():
    """The measured-x2 cancellation sampled at 1 kHz grows at ~+103 1/s; at 10 kHz it works."""
    lit = load_params(LITERAL)
    assert _mode_growth(lit, 1000.0) > 50.0
    assert np.max(np.abs(np.linalg.eigvals(_loop(lit, 10000.0)))) < 1.0


@pytest.mark.parametrize("bad, reason", [
    ({"K3": -1.0}, "K3 must be >= 0"),
    ({"K1": float("nan")}, "K1 must be finite"),
    ({"u_max": 0.0}, "u_max must be > 0"),
    ({"law": "magic"}, "law must be one of ('comp', 'nocomp', 'pi')"),
    ({"K0": 1e12}, "K0, K1, K2, K1v do not make the tracking-error matrix Am of (31) Hurwitz"),
])
def test_invalid_gains_rejected_with_reason(bad, reason):
    """The message is exactly the one reason, naming the parameter at fault (and no other)."""
    with pytest.raises(ValueError) as err:
        Gains.from_dict({**load_params()["controller_node"], **bad})
    assert str(err.value) == reason


def test_no_wind_up_of_e0_while_saturated():
    """e0 drives K0v's flow: while the current sits at u_max in the direction the error asks for, it
    is held (a CAN run with 60 % of the encoder frames missing wound up into the stroke limit)."""
    from eha_control.control.controller import TrackingController
    from eha_control.control.design import controller_gains

    model, gains, _ = controller_gains(load_params()["controller_node"], 1e-3)
    ctl = TrackingController(model, gains, 1e-3)
    ref = (0.02, 0.0, 0.0, 0.0)  # 20 mm ahead: u at +u_max, e1 < 0
    ctl.step(ref, 0.0, 0.0, 0.0, 0.0)
    assert ctl.saturated
    e0 = ctl.e0
    for _ in range(10):
        ctl.step(ref, 0.0, 0.0, 0.0, 0.0)
    assert ctl.e0 == e0  # held
    ctl.step((-0.02, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)  # the error reverses: integrating unwinds
    assert ctl.e0 > e0


def test_pi_integrates_no_wind_up_while_saturated_in_the_errors_direction():
    """The PI baseline's conditional integration: saturated by its own error (1 m away: Kp*e = 7440 mA), the
    integral stays at 0; saturated by the feed-forward against a small error of the other sign, it integrates."""
    from eha_control.control.controller import TrackingController

    cp = {**load_params()["controller_node"], "law": "pi"}
    model, gains, _ = controller_gains(cp, 1e-3)
    ctl = TrackingController(model, gains, 1e-3)
    for _ in range(20):
        assert ctl.step((1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0) == gains.u_max
    assert ctl.pi_int == 0.0
    for _ in range(20):  # x1d' = 1 m/s: Kff*v = 74.4 mA; e = -1 um
        assert ctl.step((0.0, 1.0, 0.0, 0.0), 1e-6, 0.0, 0.0, 0.0) == gains.u_max
    assert ctl.pi_int == pytest.approx(20 * 1e-3 * -1e-6, rel=1e-9)
