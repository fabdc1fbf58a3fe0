"""./eha.sh identify: the fit on data with known parameters, bad bags, the overlay it writes."""
from __future__ import annotations

import numpy as np
import pytest

from eha_control.config import load_params
from eha_control.control.paper_cases import case_params
from eha_control.tools.cli import main
from eha_control.tools.identify import WHITE_P, IdentifyError, fit, one_period_pairs, overlay
from eha_sim.simulate import simulate

TRUE = {"alpha": 0.8, "gamma": 1.15, "m": 1.5}  # plant / model, the mismatched plant (and a = 30 N)


def _plant_params(profile: str = "ident", params: str | None = None, **plant):
    """Case 4 on the mismatched plant (a params file's plant, e.g. config/rig_like.yaml, under it)."""
    p = case_params("4", load_params(params))
    pp = p["plant_node"]
    for k, f in TRUE.items():
        pp[k] = pp[k] * f
    pp.update(dist_a=30.0, **plant)
    p["reference_node"]["profile"] = profile
    return p


def _plant_run(profile: str = "ident", duration: float = 6.0, params: str | None = None, **plant):
    """`_plant_params` simulated -> samples, params."""
    p = _plant_params(profile, params, **plant)
    return _samples(simulate(p, duration)), p


def _samples(tr) -> dict[str, np.ndarray]:
    """A simulated trace's samples after 0.5 s, the current clipped to the driver's 10 mA."""
    t = np.array(tr.t)
    sel = t >= 0.5
    return {"t": t[sel], "x1": np.array(tr.x1)[sel], "x2": np.array(tr.x2)[sel], "x3": np.array(tr.x3)[sel],
            "u": np.clip(np.array(tr.u), -10.0, 10.0)[sel]}


def test_fit_recovers_the_plant_from_the_identification_profile():
    """Noise-free samples of the mismatched plant under Case 4 with the ident profile: every parameter of
    (7) and (6) identified, within 1 % (the one-step prediction models what the held current does
    within a period: the equation-error stage alone put the mass at -0.87 kg)."""
    sig, p = _plant_run()
    f = fit(sig, p, 1e-3)
    pp = p["plant_node"]
    truth = {"m": pp["m"], "dist_a": 30.0, "dist_m_L": pp["dist_m_L"], "dist_r": pp["dist_r"], "alpha": pp["alpha"],
             "beta": pp["beta"], "G": pp["gamma"] * pp["kv"]}
    for name, v in truth.items():
        e = f.estimates[name]
        assert e.identifiable, (name, e.why)
        assert e.value == pytest.approx(v, rel=0.01), name
        assert e.ci95[0] <= v <= e.ci95[1] or abs(e.value / v - 1) < 1e-6, name
    assert f.estimates["b"].identifiable and abs(f.estimates["b"].value) < 1.0  # b = 0 N s/m, as ~0
    ov = overlay(f, p)["controller_node"]["ros__parameters"]
    assert ov["gamma"] == pytest.approx(pp["gamma"], rel=0.01) and ov["m"] == pytest.approx(pp["m"], rel=0.01)


def test_lost_samples_only_the_pairs_one_period_apart_are_fitted():
    """A CAN path loses frames: with one sample in 250 gone (and a burst of 20), the fit uses only the pairs
    one period apart and stage 1 filters each stretch: the same parameters, within 1 %."""
    sig, p = _plant_run()
    keep = np.ones(len(sig["t"]), bool)
    keep[::250] = False
    keep[2000:2020] = False
    sig = {k: v[keep] for k, v in sig.items()}
    sig["pair"] = one_period_pairs(sig["t"], 1e-3)
    assert 0.99 < np.mean(sig["pair"]) < 1.0
    f = fit(sig, p, 1e-3)
    pp = p["plant_node"]
    for name, v in {"m": pp["m"], "dist_a": 30.0, "alpha": pp["alpha"], "G": pp["gamma"] * pp["kv"]}.items():
        assert f.estimates[name].identifiable and f.estimates[name].value == pytest.approx(v, rel=0.01), name


def test_a_still_piston_is_a_clear_error():
    sig, p = _plant_run("step", duration=1.5, disturbance_enabled=False)
    sig = {k: v[-700:] for k, v in sig.items()}  # after the step: holding
    with pytest.raises(IdentifyError, match="hardly moves"):
        fit(sig, p, 1e-3)


def test_bad_bags_one_line_and_exit_2(tmp_path, capsys):
    assert main(["identify", str(tmp_path / "absent.mcap")]) == 2
    assert "no such bag" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    assert main(["identify", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eha.sh identify: ") and err.count("\n") == 1
    assert main(["identify", str(junk), "--window", "3", "1"]) == 2
    assert "--window needs 0 <= T0 < T1" in capsys.readouterr().err
    for bad in ("soon", "-1e-3", "nan"):
        assert main(["identify", str(junk), f"--command-delay={bad}"]) == 2
        err = capsys.readouterr().err
        assert "--command-delay is 'auto' or a delay >= 0" in err and err.count("\n") == 1


def test_the_overlay_is_read_back_by_run_and_rerun(tmp_path):
    """The overlay identify writes is a params file `run` (load_params) and `replay --rerun` take."""
    from pathlib import Path

    from eha_control.config import load_params
    from eha_control.tools.identify import write_overlay

    sig, p = _plant_run(duration=3.0)
    f = fit(sig, p, 1e-3)
    out = Path(tmp_path) / "model.yaml"
    write_overlay(f, p, out, "test")
    q = load_params(out)  # what ./eha.sh run --params and replay --rerun --params do first
    for node in ("dob_node", "controller_node"):
        assert q[node]["m"] == pytest.approx(p["plant_node"]["m"], rel=0.01)
        assert q[node]["gamma"] == pytest.approx(p["plant_node"]["gamma"], rel=0.01)
    assert q["plant_node"]["m"] == load_params()["plant_node"]["m"]  # the plant is not the overlay's
    assert "# The load (6) identified with it" in out.read_text()


def test_a_rig_like_plant_shows_in_the_residuals():
    """The synthetic run on config/rig_like.yaml's plant (spool, null bias, structure, Stribeck, offsets:
    effects (7) lacks) is fitted; its one-step pressure residual shows the structure the model misses
    (measured 12.9 kPa), where the mismatched ideal plant's is rounding (measured 3e-11 Pa)."""
    from eha_control.config import config_file

    fits = [fit(*_plant_run(params=f), 1e-3) for f in (None, config_file("rig_like.yaml"))]
    ideal, rig = (f.residual_rms["one-step x3 [Pa]"] for f in fits)
    assert ideal < 1.0 and rig > 1e3
    # and identify says so: the output-error residuals are far from white (what the model lacks carries
    # over from sample to sample), so the intervals cannot be taken to hold the plant
    assert fits[1].structure_limited and max(fits[1].whiteness.values()) < WHITE_P


def test_output_error_fit_holds_the_plant_on_a_noisy_bag():
    """The coverage study's first plant with its sensor noise (0.2 um, 0.2 mm/s, 0.02 bar): the output-error
    fit simulates the model from fitted window states, so the noise is an output error only; every 95 %
    interval holds the plant's value, and the residuals pass the whiteness test (the model's structure is
    the plant's: no structure-limited warning)."""
    from eha_control.tools.coverage import NOISE, plant, truth

    p = plant(0, False, NOISE)
    sig = _samples(simulate(p, 6.0))
    f = fit(sig, p, 1e-3)
    assert f.method == "output-error" and not f.structure_limited, f.whiteness
    for name, v in truth(p).items():
        lo, hi = f.estimates[name].ci95
        assert lo <= v <= hi, (name, v, lo, hi)


def test_coverage_study_on_two_exact_bags():
    """The coverage code path on two short noise-free bags of varied plants: the table has a row per
    printed interval, every bag counted, and each interval holds its plant's value (the data are the
    model's own, so only the integrator's round-off is left)."""
    from eha_control.tools.coverage import NAMES, study, table

    rows = study(2, duration=3.0, exact=True)
    assert list(rows) == list(NAMES)
    for name, r in rows.items():
        assert r.bags == 2 and r.inside == 2, name
    lines = table(rows).splitlines()
    assert lines[0].startswith("| parameter | truth inside") and len(lines) == 2 + len(NAMES)
    assert all(line.count("|") == 4 for line in lines)


def test_a_command_delay_is_modelled_when_given():
    """Over CAN each current reaches the valve some time after the sample it answers (the bridge's tx_offset
    and the frames' latency). The mismatched plant under Case 4 with a 0.6 ms delay, noise-free: with the delay
    given, every parameter within 0.5 %; taken for 0 (the held-current model of a lockstep run), the mass comes
    out 30 % or more off."""
    p = _plant_params()
    pp = p["plant_node"]
    sig = _samples(simulate(p, 4.0, command_delay=6e-4))
    truth = {"m": pp["m"], "alpha": pp["alpha"], "G": pp["gamma"] * pp["kv"], "dist_a": 30.0}
    right = fit(sig, p, 1e-3, command_delay=6e-4)
    assert right.command_delay == 6e-4
    for name, v in truth.items():
        assert right.estimates[name].value == pytest.approx(v, rel=5e-3), name
    wrong = fit(sig, p, 1e-3, command_delay=0.0).estimates["m"]
    assert not wrong.identifiable or abs(wrong.value / pp["m"] - 1) > 0.3
