"""The rig effects of eha_sim's plant, each against its equation (docs/design.md "Rig effects"), the plant
with every effect off against RK4 on the model's own rhs, and config/rig_like.yaml."""
from __future__ import annotations

import math
import re
from dataclasses import fields, replace

import numpy as np
import pytest

from eha_control.config import ConfigError, config_file, load_params, read_overlay
from eha_control.control.paper_cases import case_params
from eha_control.model.eha import EHAParams, rhs, rhs_params
from eha_sim.kernel import rig_rhs_python
from eha_sim.plant import EHAPlant, RigEffects, SensorModel
from eha_sim.rig_emulator import emulator_params
from eha_sim.simulate import simulate

DT = 1e-3
PP = load_params()["plant_node"]
IDEAL = EHAParams.from_dict(PP)  # the paper's plant, disturbance (6) on
RIG_LIKE = load_params(config_file("rig_like.yaml"))["plant_node"]


def _model_rk4(p: EHAParams, x: tuple[float, float, float], u: float, dt: float, n: int
               ) -> tuple[float, float, float]:
    """RK4 on the model's rhs alone, the plant of the paper cases (the same arithmetic as the kernel's loop)."""
    q = rhs_params(p)
    x1, x2, x3 = x
    h = dt / n
    hh, h6 = 0.5 * h, h / 6.0
    for _ in range(n):
        a1, a2, a3 = rhs(x1, x2, x3, u, *q)
        b1, b2, b3 = rhs(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, u, *q)
        c1, c2, c3 = rhs(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, u, *q)
        d1, d2, d3 = rhs(x1 + h * c1, x2 + h * c2, x3 + h * c3, u, *q)
        x1 += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x2 += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x3 += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        x3 = min(max(x3, -p.Ps), p.Ps)
    return x1, x2, x3


@pytest.mark.parametrize("off", [RigEffects(), RigEffects.from_dict(PP),
                                 RigEffects(valve_zeta=0.7, dist_v_s=0.01, struct_m=0.2, struct_c=3.0)])
def test_every_effect_off_is_the_model_bit_for_bit(off):
    """Effects off (their companions' values do not matter): the paper's plant exactly, through the Coulomb
    reversals of a sine and, one RK4 step per call, through the supply clamp (as test_plant's kernel test)."""
    assert not off.any
    sine = [2.0 * math.sin(2 * math.pi * 3.0 * k * DT) for k in range(2000)]
    square = [(10.0 if (k // 1000) % 2 == 0 else -10.0) for k in range(4000)]
    clamped = 0
    for currents, start, dt, n in ((sine, (0.0, 0.0, 0.0), DT, 20), (square, (0.0, -3.0, 0.9 * IDEAL.Ps), 5e-5, 1)):
        plant = EHAPlant(IDEAL, n, off)
        plant.reset(*start)
        x = start
        for k, u in enumerate(currents):
            plant.advance(u, dt)
            x = _model_rk4(IDEAL, x, u, dt, n)
            assert plant.state == x, f"period {k}"
            clamped += abs(x[2]) == IDEAL.Ps
            sg = 1.0 if x[1] > 0 else -1.0 if x[1] < 0 else 0.0
            assert plant.disturbance() == IDEAL.dist_a * sg + IDEAL.dist_m_L * math.sin(IDEAL.dist_r * x[0])
        assert (plant.xv, plant.vv, plant.y, plant.vy) == (0.0, 0.0, start[0], start[1])
    assert clamped > 0


def test_paper_cases_keep_the_ideal_plant():
    """config/eha.yaml has every effect off: the paper cases' plant is (7) with (6)."""
    assert not RigEffects.from_dict(PP).any and RigEffects.from_dict(RIG_LIKE).any
    s = SensorModel.from_dict(PP)
    assert (s.offset_x1, s.offset_x3) == (0.0, 0.0)


def _spool_plant(**rig) -> EHAPlant:
    """No load, no friction: the spool alone decides the flow."""
    p = replace(IDEAL, disturbance_enabled=False)
    return EHAPlant(p, 20, RigEffects(**rig))


def test_spool_step_response_is_the_second_order_of_omega_v_zeta_v():
    """xv'' = omega_v^2 (i - xv) - 2 zeta_v omega_v xv': the step response against the closed form, and its
    overshoot exp(-pi zeta/sqrt(1 - zeta^2)) at the peak time pi/omega_d. RK4 at omega_v h = 0.03: local error
    (omega_v h)^5/120 ~ 2e-10, so 1e-6 of the step is the tolerance."""
    w, z = 2 * math.pi * 100.0, 0.5
    plant = _spool_plant(valve_omega=w, valve_zeta=z)
    wd = w * math.sqrt(1.0 - z * z)
    dt = 1e-4
    peak = (0.0, 0.0)
    for k in range(1, 301):
        plant.advance(1.0, dt, 2)
        t = k * dt
        want = 1.0 - math.exp(-z * w * t) * (math.cos(wd * t) + z / math.sqrt(1.0 - z * z) * math.sin(wd * t))
        assert plant.xv == pytest.approx(want, abs=1e-6), t
        peak = max(peak, (plant.xv, t))
    assert peak[0] - 1.0 == pytest.approx(math.exp(-math.pi * z / math.sqrt(1.0 - z * z)), rel=2e-3)
    assert peak[1] == pytest.approx(math.pi / wd, abs=dt)  # the sampled peak: within one sample


def test_spool_stroke_limits_the_flow():
    """A 20 mA command with a 9 mA stroke: the spool rests at 9 mA and the valve delivers the flow of 9 mA;
    without the spool's dynamics the command itself is limited."""
    for rig in ({"valve_omega": 2 * math.pi * 100.0, "valve_zeta": 0.7, "valve_stroke": 9.0}, {"valve_stroke": 9.0}):
        plant = _spool_plant(**rig)
        top = 0.0
        for _ in range(50):
            plant.advance(20.0, DT)
            top = max(top, plant.xv)
        if "valve_omega" in rig:
            assert top == 9.0 and plant.xv == 9.0 and plant.vv == 0.0
        d3 = rig_rhs_python(plant.x1, 0.0, plant.x3, plant.xv, plant.vv, 0.0, 0.0, 20.0,
                            *rhs_params(plant.p), *plant.rig.kernel_params())[2]
        p = plant.p
        assert d3 == pytest.approx(-p.beta * plant.x3 + p.g * math.sqrt(p.Ps - plant.x3) * 9.0, rel=1e-12)


@pytest.mark.parametrize("spool", [False, True])
def test_null_bias_no_flow_at_the_bias_current(spool):
    """i = i_null holds the piston at rest exactly (zero flow); 0 mA moves it at the flow of -i_null, the
    no-load speed -g sqrt(Ps) i_null / alpha (as the emulator's flow-gain test: 1e-3 over 50 ripples)."""
    rig = {"valve_null": 0.3, **({"valve_omega": 628.3, "valve_zeta": 0.7} if spool else {})}
    plant = _spool_plant(**rig)
    plant.reset()
    plant.xv = 0.3  # the spool where the bias current holds it
    for _ in range(200):
        plant.advance(0.3, DT)
    assert plant.state == (0.0, 0.0, 0.0)
    plant = _spool_plant(**rig)
    xs = []
    for _ in range(400):
        plant.advance(0.0, DT)
        xs.append(plant.x1)
    t = np.arange(1, 401) * DT
    v = np.polyfit(t[50:], np.array(xs[50:]), 1)[0]
    p = plant.p
    assert v == pytest.approx(-p.g * math.sqrt(p.Ps) * 0.3 / p.alpha, rel=1e-3)


def test_load_offset_and_stribeck_in_the_force_balance():
    """x2' = (A x3 - d) / m with d = a sgn(x2) + (a_s - a) exp(-(x2/v_s)^2) sgn(x2) + m_L sin(r (x1 - x0))."""
    rig = RigEffects(dist_x0=0.001, dist_a_s=30.0, dist_v_s=0.01)
    p = IDEAL
    for x1, x2, x3 in ((0.004, 0.02, 2e5), (-0.003, -0.004, -1e5), (0.0, 0.0, 3e4), (0.001, 0.01, 0.0)):
        acc = rig_rhs_python(x1, x2, x3, 0.0, 0.0, 0.0, 0.0, 1.0, *rhs_params(p), *rig.kernel_params())[1]
        sg = math.copysign(1.0, x2) if x2 else 0.0
        d = p.dist_a * sg + (30.0 - p.dist_a) * math.exp(-(x2 / 0.01) ** 2) * sg + \
            p.dist_m_L * math.sin(p.dist_r * (x1 - 0.001))
        assert acc == pytest.approx((p.A * x3 - d) / p.m, rel=1e-12, abs=1e-9)


def _pushed(force: float, rig: RigEffects) -> float:
    """The piston's travel in 0.2 s from rest under a constant force [N] (an oil column so soft, alpha = 1e6
    Pa/m, that 1 mm of travel changes the force by 0.5 mN) against its friction, no load."""
    p = replace(IDEAL, alpha=1e6, beta=0.0, dist_m_L=0.0)
    plant = EHAPlant(p, 20, rig)
    plant.reset(0.0, 0.0, force / p.A)
    for _ in range(200):
        plant.advance(0.0, DT)
    return plant.x1


def test_stribeck_breakaway_above_the_static_friction():
    """At rest the sgn chatters by h (F + a_s) / m = 5.5 mm/s per 50 us step, which the Stribeck curve at
    v_s = 50 mm/s hardly lowers (1.2 %): 27 N stays put below a_s = 30 N (it creeps, < 1 mm in 0.2 s) and
    breaks away above; with Coulomb friction alone (20 N) 27 N slides. Sliding at (F - a)/m covers cm."""
    stribeck = RigEffects(dist_a_s=30.0, dist_v_s=0.05)
    assert abs(_pushed(27.0, stribeck)) < 1e-3
    assert _pushed(33.0, stribeck) > 0.02
    assert _pushed(27.0, RigEffects()) > 0.02
    assert abs(_pushed(-27.0, stribeck)) < 1e-3 and _pushed(-33.0, stribeck) < -0.02


def _zero_crossings(t: np.ndarray, s: np.ndarray) -> np.ndarray:
    i = np.nonzero(np.signbit(s[:-1]) != np.signbit(s[1:]))[0]
    return t[i] - s[i] * (t[i + 1] - t[i]) / (s[i + 1] - s[i])  # linear interpolation


@pytest.mark.parametrize("zeta", [0.0, 0.05])
def test_structural_mode_frequency_and_damping(zeta):
    """The load mass displaced 0.1 mm from the piston, valve shut, no friction: it rings at the structure's
    mode. The oil column (alpha*A = 1.6e7 N/m) holds the piston 2300x stiffer than k_s, so the mode is
    sqrt(k_s/m_s) within k_s/(2 alpha A) = 2e-4 (the eigenvalue of the linear system, from docs/design.md's
    equations, to 1e-4: the zero crossings over 1 s resolve the period to ~1e-6). The decay of the peaks
    gives zeta = c_s / (2 sqrt(k_s m_s)) within 2 %."""
    m_s, k_s = 0.2, 7106.0
    c_s = 2.0 * zeta * math.sqrt(k_s * m_s)
    p = replace(IDEAL, disturbance_enabled=False)
    plant = EHAPlant(p, 20, RigEffects(struct_m=m_s, struct_k=k_s, struct_c=c_s))
    plant.reset()
    plant.y = 1e-4
    dt, n = 1e-4, 10000
    rel = np.empty(n)
    for k in range(n):
        plant.advance(0.0, dt, 2)
        rel[k] = plant.y - plant.x1
    t = np.arange(1, n + 1) * dt
    zc = _zero_crossings(t, rel)
    f = (len(zc) - 1) / (2.0 * (zc[-1] - zc[0]))
    m_p, K_h = p.m - m_s, p.alpha * p.A
    a_mat = np.array([[0, 1, 0, 0, 0],
                      [-k_s / m_p, -c_s / m_p, p.A / m_p, k_s / m_p, c_s / m_p],
                      [0, -p.alpha, -p.beta, 0, 0],
                      [0, 0, 0, 0, 1],
                      [k_s / m_s, c_s / m_s, 0, -k_s / m_s, -c_s / m_s]])
    lam = np.linalg.eigvals(a_mat)
    low = lam[np.argmin(np.abs(lam.imag) + 1e9 * (np.abs(lam.imag) < 1.0))]  # the lower oscillatory pair
    assert f == pytest.approx(abs(low.imag) / (2 * math.pi), rel=1e-4)
    w_s = math.sqrt(k_s / m_s)
    assert f == pytest.approx(w_s * math.sqrt(1.0 - zeta * zeta) / (2 * math.pi), rel=k_s / (2 * K_h) + 1e-4)
    if zeta > 0.0:
        peaks = [np.max(np.abs(rel[(t >= a) & (t < b)])) for a, b in zip(zc[:-2:2], zc[2::2])]
        decay = math.log(peaks[0] / peaks[10]) / (10 / f)  # zeta*omega [1/s]
        assert decay / w_s == pytest.approx(zeta, rel=0.02)


def test_sensor_offsets_are_added_to_the_measurement():
    s = SensorModel.from_dict({**PP, "offset_x1": 1e-4, "offset_x3": 5e4})
    assert s.measure(0.002, 0.01, 1e5) == (0.002 + 1e-4, 0.01, 1e5 + 5e4)
    assert SensorModel.from_dict(PP).measure(0.002, 0.01, 1e5) == (0.002, 0.01, 1e5)


def test_rig_like_profile_loads_and_validates(tmp_path):
    """config/rig_like.yaml is a params file like the others: its values in range, the structure inside m."""
    common, sections = read_overlay(config_file("rig_like.yaml"))
    assert not common and set(sections) == {"plant_node"}
    rig = RigEffects.from_dict(RIG_LIKE)
    on = {f.name for f in fields(rig) if getattr(rig, f.name)}
    assert on == {f.name for f in fields(RigEffects)}  # every effect on
    assert rig.omega_s / (2 * math.pi) == pytest.approx(30.0, rel=1e-3)
    bad = tmp_path / "bad.yaml"
    for body, says in (("struct_m: 0.6", "struct_m=0.6 kg must be > 0 and below m=0.5 kg"),
                       ("valve_zeta: -1.0", "valve_zeta=-1.0 outside"),
                       ("valve_omga: 600.0", "did you mean 'valve_omega'")):
        bad.write_text(f"plant_node:\n  ros__parameters:\n    struct_k: 7106.0\n    struct_m: 0.2\n    {body}\n")
        with pytest.raises(ConfigError, match=says) as exc:
            load_params(bad)
        assert "\n" not in str(exc.value)


def test_the_emulator_process_takes_the_rig_like_plant(tmp_path):
    """`./eha.sh rig` and `run --with-emulator`: the rig-like plant by default; plant_profile "" keeps plant_node."""
    emu = emulator_params(None, True)
    profile = read_overlay(config_file("rig_like.yaml"))[1]["plant_node"]
    assert all(emu[k] == v for k, v in profile.items())
    assert emulator_params(None, False)["valve_omega"] == 0.0
    ideal = tmp_path / "ideal.yaml"
    ideal.write_text('rig_emulator:\n  ros__parameters:\n    plant_profile: ""\n')
    assert not RigEffects.from_dict(emulator_params(ideal, True)).any
    ideal.write_text('rig_emulator:\n  ros__parameters:\n    plant_profile: "rig_lik.yaml"\n')
    with pytest.raises(ConfigError, match=re.escape("plant_profile 'rig_lik.yaml': no such file in config/")):
        emulator_params(ideal, True)


@pytest.mark.parametrize("case", ["4", "pi"])
def test_closed_loop_on_the_rig_like_plant_stays_bounded(case):
    """The offline closed loop (cases, robustness) takes the profile through --params: it runs, tracks within
    the paper's +-1 mm, and the trace's d is the force the model leaves out (not (6))."""
    p = case_params(case, load_params(config_file("rig_like.yaml")))
    tr = simulate(p, 2.0)
    assert tr.t[-1] == pytest.approx(2.0)
    assert max(abs(a - b) for a, b in zip(tr.x1d[500:], tr.x1[500:])) < 1e-3
    ideal = simulate(case_params(case, load_params()), 2.0)
    assert tr.d != ideal.d
