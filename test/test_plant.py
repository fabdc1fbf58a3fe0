"""Plant integrator accuracy: the chosen RK4 step against a 20x finer reference solution."""
import ast
import math
from dataclasses import replace
from pathlib import Path

import pytest

from eha_control.config import config_file, load_params
from eha_control.control.paper_cases import case_params
from eha_control.model.eha import EHAParams, derivatives
from eha_sim.plant import EHAPlant, RigEffects
from eha_sim.simulate import metrics, simulate

DT = 1e-3


def _replay(p: EHAParams, currents: list[float], substeps: int) -> list[tuple[float, float, float]]:
    plant = EHAPlant(p, substeps)
    out = []
    for u in currents:
        plant.advance(u, DT)
        out.append(plant.state)
    return out


def _rms(a, b, i):
    return math.sqrt(sum((x[i] - y[i]) ** 2 for x, y in zip(a, b)) / len(a))


@pytest.fixture(scope="module")
def case_inputs():
    out = {}
    for case in ("1", "4"):
        prm = case_params(case, load_params())
        out[case] = (EHAParams.from_dict(prm["plant_node"]), simulate(prm, 2.0).u, int(prm["plant_node"]["substeps"]))
    return out


def test_default_step_resolves_hydraulic_mode(case_inputs):
    p, _, n = case_inputs["1"]
    # omega_h * h: RK4 phase error per step ~ (omega_h h)^5 / 120; 0.29 keeps it ~1e-5 rad.
    assert p.omega_h == pytest.approx(5.74e3, rel=0.01)
    assert p.omega_h * DT / n < 0.3


def test_rk4_fourth_order_on_smooth_case(case_inputs):
    """Case 1 (no sgn(x2) friction): halving h cuts the error ~16x (measured 14x)."""
    p, u, n = case_inputs["1"]
    ref = _replay(p, u, 20 * n)
    e_half = _rms(_replay(p, u, n // 2), ref, 0)
    e_full = _rms(_replay(p, u, n), ref, 0)
    assert e_half / e_full > 8.0
    # Chosen step: position error 1e-8 m RMS, a tenth of Case 1's tracking error (~7e-8 m).
    assert e_full < 2e-8
    assert _rms(_replay(p, u, n), ref, 2) * p.A < 0.5  # force error [N], Case 1 force ~1.6 N


def test_accuracy_with_coulomb_friction(case_inputs):
    """With sgn(x2) the order drops at each reversal; error stays well below Case 4's RMS (5e-7 m)."""
    p, u, n = case_inputs["4"]
    ref = _replay(p, u, 20 * n)
    assert _rms(_replay(p, u, n), ref, 0) < 2.5e-7


def test_derivatives_match_model_7():
    prm = load_params()["plant_node"]
    p = EHAParams.from_dict({**prm, "disturbance_enabled": True})
    x1, x2, x3, u = 0.004, 0.02, 2e5, 1.5
    d = p.dist_a + p.dist_m_L * math.sin(p.dist_r * x1)
    f = derivatives(p, x1, x2, x3, u)
    assert f[0] == x2
    assert f[1] == pytest.approx((p.A * x3 - d) / p.m)
    assert f[2] == pytest.approx(-p.alpha * x2 - p.beta * x3 + p.gamma * p.kv * math.sqrt(p.Ps - x3) * u)


def test_supply_pressure_limits_load_pressure():
    p = EHAParams.from_dict(load_params()["plant_node"])
    plant = EHAPlant(p, 20)
    plant.reset(0.0, 0.0, 0.0)
    for _ in range(50):
        plant.advance(10.0, DT)
        assert abs(plant.x3) <= p.Ps


def test_replaced_parameters_take_effect():
    """plant_node swaps `plant.p` on a live parameter change; the bound right-hand side must follow."""
    base = EHAParams.from_dict(load_params()["plant_node"])
    heavy = EHAParams.from_dict({**load_params()["plant_node"], "m": 5.0})
    a, b, c = EHAPlant(base, 20), EHAPlant(base, 20), EHAPlant(heavy, 20)
    for plant in (a, b, c):
        plant.advance(1.0, DT)
    b.p = heavy
    for plant in (a, b, c):
        plant.advance(1.0, DT)
    ref = EHAPlant(base, 20)
    ref.advance(1.0, DT)
    ref.p = heavy
    ref.advance(1.0, DT)
    assert b.state == ref.state and b.state != a.state
    assert abs(b.x2) < abs(a.x2)  # 10x the mass accelerates less in the second period


def test_rhs_arrays_is_the_model():
    """The array form identify fits with evaluates (7) with (6) as derivatives() does."""
    import numpy as np

    from eha_control.model.eha import EHAParams, derivatives, rhs_arrays

    p = EHAParams(m=0.75, A=5.058e-4, k=10.0, b=3.0, Ps=2.1e7, alpha=3.2e10, beta=2.1, gamma=7.2e9, kv=1.333e-5,
                  dist_a=30.0, dist_m_L=294.0, dist_r=62.83, disturbance_enabled=True)
    rng = np.random.default_rng(1)
    x1, x2, x3, u = rng.normal(0, 0.01, 50), rng.normal(0, 0.05, 50), rng.normal(0, 1e6, 50), rng.normal(0, 3, 50)
    x2[::7] = 0.0  # at rest (a bag's samples can be): sgn(0) = 0, no friction
    arr = rhs_arrays(p.m, p.A, p.k, p.b, p.Ps, p.alpha, p.beta, p.g, p.dist_a, p.dist_m_L, p.dist_r, x1, x2, x3, u)
    for i in range(50):
        want = derivatives(p, x1[i], x2[i], x3[i], u[i])
        assert [float(v[i]) for v in arr] == pytest.approx(want, rel=1e-12)


def _kernel_vs_python(p: EHAParams, currents, substeps: int, dt: float, start=(0.0, 0.0, 0.0),
                      rig: RigEffects | None = None) -> tuple[int, int]:
    """Advance two plants with the same currents, `advance` (numba) and `advance_python` (the reference),
    asserting after every period that every state (with the rig's) is identical. Returns (periods, clamped
    periods)."""
    fast, ref = EHAPlant(p, substeps, rig or RigEffects()), EHAPlant(p, substeps, rig or RigEffects())
    fast.reset(*start)
    ref.reset(*start)
    clamped = 0
    for k, u in enumerate(currents):
        fast.advance(u, dt)
        ref.advance_python(u, dt)
        got, want = ([fast.x1, fast.x2, fast.x3, fast.i_valve, fast.xv, fast.vv, fast.y, fast.vy],
                     [ref.x1, ref.x2, ref.x3, ref.i_valve, ref.xv, ref.vv, ref.y, ref.vy])
        assert got == want, f"period {k}: numba {got} != python {want}"
        clamped += abs(ref.x3) == p.Ps
    assert fast.t == ref.t
    return len(currents), clamped


# The numba kernel (eha_sim.kernel) is the Python integrator's own code, compiled, around the model's rhs compiled
# too, without fastmath (no FMA contraction); sin is the same libm call and sqrt is correctly rounded in both, so
# the two are bit-identical: measured max difference 0.0 on every input below.
# Any difference would mean the arithmetic changed, not rounding noise, so equality is what is asserted.
@pytest.mark.parametrize("case", ["1", "4"])
@pytest.mark.parametrize("valve_tau", [0.0, 1e-3])
def test_kernel_is_the_python_reference_on_closed_loop_currents(case_inputs, case, valve_tau):
    """The 2 s closed-loop currents of Case 1 (no disturbance) and Case 4 (sgn friction and sin load)."""
    p, u, n = case_inputs[case]
    assert p.disturbance_enabled == (case == "4")
    _kernel_vs_python(replace(p, valve_tau=valve_tau), u, n, DT)


@pytest.mark.parametrize("dist", [False, True])
@pytest.mark.parametrize("valve_tau", [0.0, 2e-3])
def test_kernel_is_the_python_reference_on_sine_current(dist, valve_tau):
    p = replace(EHAParams.from_dict(load_params()["plant_node"]), disturbance_enabled=dist, valve_tau=valve_tau)
    u = [math.sin(2 * math.pi * 3.0 * k * DT) + 0.3 * math.sin(2 * math.pi * 17.0 * k * DT) for k in range(3000)]
    _kernel_vs_python(p, u, 20, DT)


@pytest.mark.parametrize("valve_tau", [0.0, 1e-3])
def test_kernel_is_the_python_reference_through_the_supply_clamp(valve_tau):
    """One RK4 step per call, so a period ending at |x3| = Ps is a step the clamp cut (measured: 3 of 4000)."""
    p = replace(EHAParams.from_dict(load_params()["plant_node"]), valve_tau=valve_tau)
    u = [(10.0 if (k // 1000) % 2 == 0 else -10.0) for k in range(4000)]
    _, clamped = _kernel_vs_python(p, u, 1, 5e-5, start=(0.0, -3.0, 0.9 * p.Ps))
    assert clamped > 0


def test_eha_control_never_imports_numba():
    """numba is the simulator's (eha_sim) dependency; the rig side's code must not need it."""
    root = Path(__file__).resolve().parent.parent / "eha_control"
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n == "numba" or n.startswith("numba.") for n in names), path


RIG_LIKE = load_params(config_file("rig_like.yaml"))["plant_node"]


@pytest.mark.parametrize("valve_tau", [0.0, 1e-3])
def test_kernel_is_the_python_reference_with_the_rig_effects(valve_tau):
    """config/rig_like.yaml's effects (spool, stroke limit reached, null bias, offset load, Stribeck, structure)
    through a sine and 12 mA steps: the kernel is still its Python source, bit for bit."""
    p = replace(EHAParams.from_dict(RIG_LIKE), valve_tau=valve_tau)
    rig = RigEffects.from_dict(RIG_LIKE)
    u = [3.0 * math.sin(2 * math.pi * 2.0 * k * DT) + (12.0 if (k // 500) % 4 == 1 else 0.0) for k in range(3000)]
    _kernel_vs_python(p, u, 20, DT, rig=rig)


@pytest.fixture(scope="module")
def rig_case1():
    prm = case_params("1", load_params(config_file("rig_like.yaml")))
    return EHAParams.from_dict(prm["plant_node"]), RigEffects.from_dict(prm["plant_node"]), simulate(prm, 2.0).u


def test_rk4_fourth_order_with_the_rig_states(rig_case1):
    """Case 1's currents on the rig-like plant without (6) (so smooth: spool, null bias, structure; the stroke
    is not reached): halving h cuts the error ~16x (measured 11.7x), and the chosen step's position error is
    1.3e-9 m RMS, the load mass's 4e-12 m, against a 20x finer step (measured 2026-12-21)."""
    p, rig, u = rig_case1

    def replay(n: int) -> list[tuple[float, float, float, float]]:
        plant, out = EHAPlant(p, n, rig), []
        for v in u:
            plant.advance(v, DT)
            out.append((plant.x1, plant.x2, plant.x3, plant.y))
        return out

    ref = replay(400)
    e_half, e_full = _rms(replay(10), ref, 0), _rms(replay(20), ref, 0)
    assert e_half / e_full > 8.0
    assert e_full < 1e-8 and _rms(replay(20), ref, 3) < 1e-10
    assert _rms(replay(20), ref, 2) * p.A < 0.1  # force error [N]


def test_closed_loop_figures_on_the_rig_like_plant_hold_at_a_finer_step():
    """With Stribeck friction and the structure the closed loop keeps small limit cycles (force oscillations at
    ~85 and ~175 Hz, measured): trajectories at two steps part at the size of the error itself, so what the
    step must keep is the figures: Case 4's RMS error over 1-3 s at the plant's step within 15 % of a 20x finer
    step's (measured 4 %: 5.03 vs 5.25 um)."""
    prm = case_params("4", load_params(config_file("rig_like.yaml")))
    fine = case_params("4", load_params(config_file("rig_like.yaml")))
    fine["plant_node"]["substeps"] = 20 * int(prm["plant_node"]["substeps"])
    got, want = (metrics(simulate(q, 3.0), 1.0, 3.0)["rms_err_mm"] for q in (prm, fine))
    assert got == pytest.approx(want, rel=0.15)
