"""Sampled-data design (control/design.py): the exact-ZOH loop, gains derived per model, the bounds."""
import copy
import dataclasses
import math

import numpy as np
import pytest

from eha_control.config import load_params
from eha_control.control.design import (
    FLOW_GAIN_RTOL,
    FLOW_GAIN_SCAN,
    STATE_NAMES,
    command_delay,
    controller_gains,
    design_gains,
    expm,
    flow_gain_range,
    least_damped_pole,
    loop_matrix,
    poles,
    zoh,
    zoh_delayed,
)
from eha_control.control.paper_cases import case_params
from eha_sim.plant import EHAPlant

CP = case_params("4", load_params())["controller_node"]
DT = 1e-3


def _fast_growth(jac: np.ndarray) -> float:
    """Largest real part [1/s] of the loop's poles faster than 1 /s (the slow e0 pole left out)."""
    s = poles(jac, DT)
    return float(max(s.real[np.abs(s) > 1.0]))


def test_expm_matches_closed_forms():
    """A rotation by the hydraulic mode's angle per period (914 Hz at 1 kHz: 5.74 rad) and a Jordan block:
    exact to round-off (scaling by 2^-5, 20 Taylor terms: truncation ~1e-31, squaring ~1e-15 relative).
    (7)'s own matrix is no check of the series: its units make the scaling so deep that only the linear
    term counts.)"""
    w, lam = 2 * math.pi * 914.0e-3, -0.7
    rot = np.array([[0.0, w], [-w, 0.0]])
    assert np.allclose(expm(rot), [[math.cos(w), math.sin(w)], [-math.sin(w), math.cos(w)]], rtol=0, atol=1e-12)
    jordan = np.array([[lam, 1.0], [0.0, lam]])
    assert np.allclose(expm(jordan), math.exp(lam) * np.array([[1.0, 1.0], [0.0, 1.0]]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("change", [{}, {"b": 200.0, "k": 1e5}])
def test_zoh_is_the_plant_integrator_linearized(change):
    """Phi, Gam of the exact hold agree with the simulator's RK4 plant (20 substeps) about rest; also with
    viscous friction and a load spring (b = 200 N s/m, the robustness variant, k = 1e5 N/m; the model's
    b and k are 0)."""
    model, _, _ = controller_gains(CP, DT)
    model = dataclasses.replace(model, **change)
    phi, gam, _ = zoh(model, DT)
    h = (1e-9, 1e-7, 1.0, 1e-6)  # x1, x2, x3, u [mA]

    def period(x: np.ndarray) -> np.ndarray:
        pl = EHAPlant(copy.copy(model), 20)
        pl.reset(*x[:3])
        pl.advance(float(x[3]), DT)
        return np.array(pl.state)
    jac = np.column_stack([(period(np.eye(4)[j] * h[j]) - period(-np.eye(4)[j] * h[j])) / (2 * h[j]) for j in range(4)])
    # RK4 at 20 substeps carries ~(omega_h h)^4 of error per period on the 914 Hz mode: 3e-4 (Phi) and
    # 1.6e-3 (Gam) relative measured; the hold itself is exact
    assert np.allclose(jac[:, :3], phi, rtol=1e-3, atol=1e-3 * np.abs(phi))
    assert np.allclose(jac[:, 3], gam, rtol=5e-3)


@pytest.mark.parametrize("frac", [0.3, 0.5])
def test_delayed_hold_is_the_plant_integrator_with_the_command_switching_late(frac):
    """Phi, Gam0, Gam1 of the delayed hold agree with the RK4 plant (20 substeps) about rest when the period's
    command acts only from `frac` of the period on, the previous one before it (the CAN path's command delay)."""
    model, _, _ = controller_gains(CP, DT)
    delay = frac * DT
    phi, gam0, gam1, _ = zoh_delayed(model, DT, delay)
    h = (1e-9, 1e-7, 1.0, 1e-6, 1e-6)  # x1, x2, x3, u [mA], u_prev [mA]
    n_early = round(20 * frac)

    def period(x: np.ndarray) -> np.ndarray:
        pl = EHAPlant(copy.copy(model), 20)
        pl.reset(*x[:3])
        pl.advance(float(x[4]), delay, n_early)
        pl.advance(float(x[3]), DT - delay, 20 - n_early)
        return np.array(pl.state)
    jac = np.column_stack([(period(np.eye(5)[j] * h[j]) - period(-np.eye(5)[j] * h[j])) / (2 * h[j]) for j in range(5)])
    # the RK4 error of the test above (3e-4 relative on Phi, 1.6e-3 on Gam); the hold itself is exact
    assert np.allclose(jac[:, :3], phi, rtol=1e-3, atol=1e-3 * np.abs(phi))
    assert np.allclose(jac[:, 3], gam0, rtol=5e-3)
    assert np.allclose(jac[:, 4], gam1, rtol=5e-3)
    assert np.allclose(gam0 + gam1, zoh(model, DT)[1], rtol=1e-9)  # the same current held all period: the hold


def test_the_loop_matrix_plant_rows_are_the_delayed_hold():
    """In the sampled closed loop the plant's next state depends on the previous period's current through
    Gam1 alone (the controller computes u from the state, not from u_prev)."""
    model, gains, _ = controller_gains(CP, DT)
    _, _, gam1, _ = zoh_delayed(model, DT, 0.5 * DT)
    jac = loop_matrix(model, gains, float(CP["KP"]), float(CP["KI"]), DT, delay=0.5 * DT)
    u_prev = STATE_NAMES.index("u_prev")
    assert np.allclose(jac[:3, u_prev], gam1, rtol=1e-6)


def test_nominal_design_is_the_configured_gains_and_stable():
    """config/eha.yaml's Kd3, Kd2 (the override) are what the design derives for the paper's model."""
    model, gains, d = controller_gains(CP, DT)
    assert (gains.Kd3, gains.Kd2) == (float(CP["Kd3"]), float(CP["Kd2"]))
    assert _fast_growth(loop_matrix(model, gains, float(CP["KP"]), float(CP["KI"]), DT)) < 0.0
    assert all(math.isfinite(e) for e in d.energy)


@pytest.mark.parametrize("change", [{"m": 0.25}, {"m": 1.0}, {"m": 2.0}, {"alpha": 0.7}, {"alpha": 1.3}])
def test_gains_follow_the_model(change):
    """The hydraulic mode from 457 Hz to 1.3 kHz: the derived loop is stable; the fixed nominal gains are
    not for each (the reason the gains follow the model)."""
    cp = {**CP, **{k: (float(CP[k]) * v if k == "alpha" else v) for k, v in change.items()}}
    model, gains, d = controller_gains(cp, DT)
    KP, KI = float(cp["KP"]), float(cp["KI"])
    assert _fast_growth(loop_matrix(model, gains, KP, KI, DT)) < 0.0
    for (f, th), e in zip(d.plants, d.energy):  # every plant of the design's set is stable
        assert math.isfinite(e), (f, th)


@pytest.mark.parametrize("change", [{"m": 0.25}, {"alpha": 1.3}])
def test_nominal_gains_unstable_where_the_mode_moves_past_the_sampling_frequency(change):
    """m x0.5 (1.3 kHz) and alpha x1.3 (1.04 kHz): the nominal Kd3, Kd2 grow (+1.6, +7.8 1/s measured)."""
    cp = {**CP, "derive_damping": False, **{k: (float(CP[k]) * v if k == "alpha" else v) for k, v in change.items()}}
    model, gains, _ = controller_gains(cp, DT)
    assert _fast_growth(loop_matrix(model, gains, float(CP["KP"]), float(CP["KI"]), DT)) > 0.0


def test_stable_with_the_adaptation_frozen_at_either_bound():
    """Plant = model, theta_hat held at theta_min or theta_max: the loop gain is off by 2x either way."""
    model, gains, _ = controller_gains(CP, DT)
    for th in (gains.theta_min, gains.theta_max):
        jac = loop_matrix(model, gains, float(CP["KP"]), float(CP["KI"]), DT, theta_hat=th)
        assert np.max(np.abs(np.linalg.eigvals(jac))) < 1.0
        assert _fast_growth(jac) < 0.0, th


def test_no_stable_pair_is_a_clear_error():
    """A grid without a stabilizing pair (here: only 0, 0 for the 1.29 kHz model): one ValueError naming
    the mode and the rate."""
    model, gains, _ = controller_gains({**CP, "m": 0.25}, DT)
    with pytest.raises(ValueError, match=r"no damping gains .*hydraulic mode 1292 Hz at 1000 Hz"):
        design_gains(model, gains, float(CP["KP"]), float(CP["KI"]), DT, (0.0,), (0.0,))


def test_the_command_delay_is_designed_for():
    """Realtime: the current reaches the valve command_delay after the sample. The zero-delay nominal
    damping grows there (+19 /s measured at 0.45 ms); the design for the delay decays; lockstep and the
    offline loop design for 0 (the plant applies each command at its sample)."""
    rt = {**CP, "lockstep": False}
    assert command_delay(CP) == 0.0 and command_delay(rt) == float(CP["command_delay"]) > 0.0
    model, g0, _ = controller_gains(CP, DT)
    _, g_rt, d_rt = controller_gains(rt, DT)
    KP, KI, tau = float(CP["KP"]), float(CP["KI"]), float(CP["command_delay"])
    assert _fast_growth(loop_matrix(model, g0, KP, KI, DT, delay=tau)) > 0.0
    assert _fast_growth(loop_matrix(model, g_rt, KP, KI, DT, delay=tau)) < 0.0
    assert all(math.isfinite(e) for e in d_rt.energy)
    with pytest.raises(ValueError, match="command delay"):
        loop_matrix(model, g0, KP, KI, DT, delay=DT)


def test_flow_gain_margin():
    """docs/design.md "Stability at the adaptation's bounds": the derived nominal loop is stable for a
    plant flow gain x0.05 (the scan's lowest) to x3.193 of the model's, one contiguous range; with
    Kd3 = -300, Kd2 = -0.1 (designed without the theta_hat set) only to x1.303. Both edges measured by
    `flow_gain_range` (bisected to 0.1 %, so asserted to 0.2 %)."""
    model, gains, _ = controller_gains(CP, DT)
    KP, KI = float(CP["KP"]), float(CP["KI"])
    for g, edge in ((gains, 3.193), (gains.with_(Kd3=-300.0, Kd2=-0.1), 1.303)):
        lo, hi, one = flow_gain_range(model, g, KP, KI, DT)
        print(f"Kd3 {g.Kd3:g}, Kd2 {g.Kd2:g}: stable for flow-gain factors x{lo:.3g} to x{hi:.4g}, "
              f"{'one contiguous range' if one else 'not contiguous'} ({len(FLOW_GAIN_SCAN)} factors scanned)")
        assert lo == FLOW_GAIN_SCAN[0] and one
        assert hi == pytest.approx(edge, rel=2 * FLOW_GAIN_RTOL)


# docs/performance.md "Plant = model" table, per model: hydraulic mode [Hz], Kd3 [1/s], Kd2, the plant-mass
# band the design holds, the least-damped pole (real part [1/s], |imaginary part| [rad/s]) as printed there
EXACT_MODELS = {
    "m 0.25 kg": ({"m": 0.25}, 1292, 50.0, -0.1, (0.50, 1.19), -12.6, 0),
    "m 0.5 (paper)": ({}, 914, -450.0, -0.07, (1.00, 1.25), -12.2, 525),
    "m 1.0": ({"m": 1.0}, 646, -300.0, -0.07, (0.59, 2.00), -15.8, 11),
    "m 2.0": ({"m": 2.0}, 457, -300.0, -0.2, (0.50, 2.00), -7.8, 11),
    "alpha x0.7": ({"alpha": 0.7}, 764, -300.0, -0.2, (0.84, 2.00), -14.9, 0),
    "alpha x1.3": ({"alpha": 1.3}, 1042, 200.0, 0.03, (0.80, 1.00), -4.2, 263),
}


@pytest.mark.parametrize("name", list(EXACT_MODELS))
def test_the_exact_model_table(name):
    """Each row of the table is what `controller_gains` derives for that model, to the digits printed."""
    change, hz, kd3, kd2, band, re, im = EXACT_MODELS[name]
    cp = {**CP, **{k: (float(CP[k]) * v if k == "alpha" else v) for k, v in change.items()}}
    model, gains, d = controller_gains(cp, DT)
    masses = [f for f, _ in d.plants]
    s = least_damped_pole(d.poles)
    print(f"{name}: {model.omega_h / (2 * math.pi):.0f} Hz, Kd3 {gains.Kd3:g}, Kd2 {gains.Kd2:g}, "
          f"x{min(masses):.2f}-x{max(masses):.2f}, least-damped pole {s.real:.1f} {s.imag:+.0f}j 1/s")
    assert round(model.omega_h / (2 * math.pi)) == hz and (gains.Kd3, gains.Kd2) == (kd3, kd2)
    assert (round(min(masses), 2), round(max(masses), 2)) == band
    assert (round(s.real, 1), round(abs(s.imag))) == (re, im)
