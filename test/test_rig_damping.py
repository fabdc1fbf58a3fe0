"""The late pressure feedback Kd3d (config/rig_damping.yaml) against a structure behind the piston."""
import dataclasses

import numpy as np
import pytest

from eha_control.config import config_file, load_params
from eha_control.control.design import STATE_NAMES, controller_gains, least_damped_pole, loop_matrix, poles
from eha_control.control.paper_cases import case_params
from eha_sim.simulate import metrics, simulate

DT = 1e-3
# config/rig_like.yaml's structure: 0.2 of the 0.5 kg behind a 30 Hz spring, 5 % damping
STRUCTURE = {"struct_m": 0.2, "struct_k": 7106.0, "struct_c": 3.77}


def _rms_um(case: str, overlay: str | None, plant: dict) -> float:
    p = case_params(case, load_params(config_file(overlay) if overlay else None))
    p["plant_node"].update(plant)
    return 1e3 * metrics(simulate(p, 6.0))["rms_err_mm"]


def test_structure_needs_the_late_pressure_term():
    """With the structure the piston's hydraulic mode sits at 1.18 kHz: the derived (Kd3, Kd2) make it grow
    (a ~180 Hz limit cycle in the samples, 3.9 um measured), PI + FF does not excite it (0.82 um), and with
    Kd3d (rig_damping.yaml) Case 4 is back at the ideal plant's order (0.25 um measured). Bounds: halfway
    between the measured figures, on a log scale."""
    derived = _rms_um("4", None, STRUCTURE)
    late = _rms_um("4", "rig_damping.yaml", STRUCTURE)
    pi = _rms_um("pi", None, STRUCTURE)
    assert derived > 2.0 * pi
    assert late < pi / 2.0


def test_late_term_keeps_the_model_loops_stable():
    """The sampled loop with Kd3d (e3_hp_prev one of its states) for the model, theta_hat at either bound and
    mass x1.25 (the derived design's set for the paper's model): every fast pole decays (measured -13.9,
    -14.9, -8.0 and -7.7 /s), and the ideal plant's Case 4 stays at its order (0.247 um against 0.225 um
    derived; the nominal bound of test_adaptation)."""
    cp = load_params(config_file("rig_damping.yaml"))["controller_node"]
    model, gains, _ = controller_gains(cp, DT)
    assert gains.Kd3d != 0.0
    kp, ki = float(cp["KP"]), float(cp["KI"])  # the DOB gains KP, KI
    for kw in ({}, {"theta_hat": gains.theta_min}, {"theta_hat": gains.theta_max},
               {"plant": dataclasses.replace(model, m=1.25 * model.m)}):
        jac = loop_matrix(model, gains, kp, ki, DT, **kw)
        assert float(np.max(np.abs(np.linalg.eigvals(jac)))) < 1.0
        assert least_damped_pole(poles(jac, DT)).real < -5.0
    assert _rms_um("4", "rig_damping.yaml", {}) <= 0.6


def test_late_term_off_is_the_derived_law():
    """Kd3d = 0 (config/eha.yaml): the state e3_hp_prev feeds nothing back, so the loop's other states do not
    depend on it."""
    cp = load_params()["controller_node"]
    model, gains, _ = controller_gains(cp, DT)
    assert gains.Kd3d == 0.0
    jac = loop_matrix(model, gains, float(cp["KP"]), float(cp["KI"]), DT)
    col = jac[:, STATE_NAMES.index("e3_hp_prev")]
    assert np.all(col == pytest.approx(0.0, abs=1e-12))
