"""The paper's cases offline (Section IV) at 1 kHz and 10 kHz: the issue's 'must show' bounds.

Measured with `nice -n 19 ./eha.sh cases` and `./eha.sh cases --rate 10000` (metrics over 2-6 s; 2-core VM,
2026-12-21), the same figures the fixture below computes, to the digit:

| rate | RMS error [mm]: case 1 | 2 | 3 | 4 | pi | d_hat err (case 4) | max abs u | force amp |
|---|---|---|---|---|---|---|---|---|
| 1 kHz | 1.356e-5 | 9.748e-4 | 2.270e-3 | 2.256e-4 | 8.247e-4 | 8.0 % | 3.75 mA | 163 N |
| 10 kHz | 2.433e-8 | 9.996e-4 | 8.535e-3 | 3.423e-4 | 4.418e-3 | 6.9 % | 3.75 mA | 162 N |

The offline loop is deterministic (the same digits on every run), so the regression bounds are these
RMS figures plus 25 %: a margin for floating-point differences between builds and for small numerical
changes, not for noise; a real change of the law or its tuning re-measures them. Case 4's feed-forward
velocity lead with its sign flipped costs 1.74x (a mutant a 2x bound let pass). The issue's own bounds
(10 um, 10 %, case 4 best) are asserted as well.
"""
import pytest

from eha_control.config import load_params
from eha_control.control.paper_cases import CASES, case_params, set_rate
from eha_sim.simulate import metrics, simulate

REGRESSION_MARGIN = 1.25  # bound / measured RMS (docstring) [-]
MEASURED_RMS_MM = {  # RMS tracking error 2-6 s [mm], measured (table above)
    1000.0: {"1": 1.356e-5, "2": 9.748e-4, "3": 2.270e-3, "4": 2.256e-4, "pi": 8.247e-4},
    10000.0: {"1": 2.433e-8, "2": 9.996e-4, "3": 8.535e-3, "4": 3.423e-4, "pi": 4.418e-3},
}


@pytest.fixture(scope="module", params=[1000.0, 10000.0], ids=["1kHz", "10kHz"])
def results(request):
    base = load_params()
    rate = request.param
    return rate, {c: metrics(simulate(set_rate(case_params(c, base), rate), 6.0)) for c in CASES}


def test_every_case_stable_and_current_bounded(results):
    rate, res = results
    for c, m in res.items():
        assert m["stable"] == 1.0, c
        if rate == 1000.0 or c != "3":  # 10 kHz case 3: the Friedland d_hat jumps at x2 = 0 (docs/design.md)
            assert m["max_abs_u_mA"] <= 10.0, c


def test_case1_and_case4_within_10um(results):
    rate, res = results
    for c in ("1", "4"):
        assert res[c]["rms_err_mm"] <= 0.01, c
        assert res[c]["rms_err_mm"] <= REGRESSION_MARGIN * MEASURED_RMS_MM[rate][c], c


def test_every_case_within_25_percent_of_its_measured_rms(results):
    rate, res = results
    for c in CASES:
        assert res[c]["rms_err_mm"] <= REGRESSION_MARGIN * MEASURED_RMS_MM[rate][c], c


def test_case4_beats_cases_2_3_and_pi(results):
    _, res = results
    for c in ("2", "3", "pi"):
        assert res["4"]["rms_err_mm"] < res[c]["rms_err_mm"], c


def test_case4_d_hat_within_10_percent(results):
    _, res = results
    assert res["4"]["d_hat_err_rel"] <= 0.10


def test_magnitudes_like_the_paper(results):
    """Figs. 5-8: |u| peaks near 4 mA; force ~1 N without, ~150-200 N with the disturbance."""
    _rate, res = results
    for c in ("1", "2", "4"):
        assert 3.0 <= res[c]["max_abs_u_mA"] <= 5.0, c
    assert res["1"]["force_amp_N"] < 5.0
    for c in ("2", "4"):
        assert 120.0 <= res[c]["force_amp_N"] <= 240.0, c


# Case 1 at 10 kHz with viscous friction and a load spring in the plant and in the controller's model, measured
# (2026-12-22): the law's model terms (flatness (25), c1, c2, the model's x2') cancel b and k, so the error stays
# near the sampling floor (2.45e-8 mm without them). A sign error in one of those terms is a force error the law
# (no DOB in case 1) leaves: b*v_ff with its sign flipped gives 1.71e-5 mm.
STIFF_MODEL = {"b": 200.0, "k": 1e5}  # [N s/m], [N/m]
STIFF_RMS_MM = 2.971e-7


def test_the_law_cancels_the_models_damper_and_spring():
    p = set_rate(case_params("1", load_params()), 10000.0)
    for node in ("plant_node", "controller_node", "dob_node"):
        p[node].update(STIFF_MODEL)
    assert metrics(simulate(p, 6.0))["rms_err_mm"] <= REGRESSION_MARGIN * STIFF_RMS_MM

