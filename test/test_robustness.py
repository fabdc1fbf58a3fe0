"""./eha.sh robustness: variant files, the jobs, the executor and the outputs (offline, no ROS graph)."""
from __future__ import annotations

import json
import re

import pytest

from eha_control.config import ConfigError, config_file, load_params
from eha_control.tools.cli import main
from eha_control.tools.executor import ExecutorSpec, run_all
from eha_control.tools.robustness import Variant, job_params, read_variants, run_job
from eha_sim.simulate import metrics, simulate

P = load_params()
JOB_RMS_MM = {"4": 2.25e-4, "pi": 8.24e-4}  # nominal run_job RMS error over 2.5 s, measured [mm]
JOB_RMS_MARGIN = 1.25  # bound / measured RMS: the offline loop is deterministic (test_cases.py's margin) [-]


def test_default_variants_cover_the_model_errors_a_rig_has():
    vs = {v.name: v for v in read_variants(config_file("robustness.yaml"), P["plant_node"])}
    a = P["plant_node"]["alpha"]
    assert vs["nominal"].plant == {} and vs["alpha x0.7"].plant == {"alpha": pytest.approx(0.7 * a)}
    assert vs["Ps to x0.8 at 3 s"].events == ((3.0, {"Ps": pytest.approx(0.8 * P["plant_node"]["Ps"])}),)
    assert vs["b = 200 N s/m"].plant == {"b": 200.0} and vs["valve lag 1 ms"].plant == {"valve_tau": 0.001}
    assert len(vs) >= 13


@pytest.mark.parametrize("text, needles", [
    ("variants:\n  low alpha: {scale: {alpah: 0.7}}\n", ("variant 'low alpha'", "'alpah'", "did you mean 'alpha'")),
    ("variants:\n  v: {scale: {alpha: -1}}\n", ("variant 'v'", "alpha must be > 0")),
    ("variants:\n  v: {set: {b: fast}}\n", ("variant 'v'", "b must be a finite number")),
    ("variants:\n  v: {sclae: {b: 1.0}}\n", ("variant 'v'", "keys are scale, set, events and model_too")),
    ("variants:\n  v: {events: [{scale: {Ps: 0.8}}]}\n", ("variant 'v'", "events[0]", "needs 't: T'")),
    ("- a\n", ("expected 'variants:'",)),
    ("variants: [1\n", ("not valid YAML",)),
])
def test_variant_file_errors_name_the_variant_and_key(tmp_path, text, needles):
    f = tmp_path / "v.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        read_variants(f, P["plant_node"])
    for n in needles:
        assert n in str(exc.value)


def test_a_variant_changes_the_plant_only():
    v = Variant("x", {"gamma": 1.0e9, "valve_tau": 0.001})
    p = job_params(P, "4", v)
    assert p["plant_node"]["gamma"] == 1.0e9 and p["plant_node"]["valve_tau"] == 0.001
    assert p["controller_node"]["gamma"] == p["dob_node"]["gamma"] == P["controller_node"]["gamma"]
    assert P["plant_node"]["gamma"] != 1.0e9  # the run's parameters are not touched


def test_supply_drop_event_changes_the_plant_from_its_time_on():
    p = job_params(P, "4", Variant("nominal", {}))
    base = simulate(p, 2.0)
    drop = simulate(p, 2.0, [(1.0, {"Ps": 0.5 * p["plant_node"]["Ps"]})])
    k = base.t.index(1.0)
    assert base.x1[: k + 1] == drop.x1[: k + 1]  # bit-identical before the event
    assert metrics(drop, 1.2, 2.0)["rms_err_mm"] > 2 * metrics(base, 1.2, 2.0)["rms_err_mm"]


def test_jobs_in_order_on_any_executor():
    jobs = [(P, Variant("nominal", {}), c, 2.5) for c in ("4", "pi")]
    rows = [o.value for o in run_all(run_job, jobs, ExecutorSpec("processes", 2))]
    assert [r["case"] for r in rows] == ["4", "pi"]
    assert rows == [run_job(j) for j in jobs]  # the executor changes nothing
    # within 25 % of the measured RMS error: a flipped feed-forward velocity lead (x1.74) is not
    assert all(not r["diverged"] and 0 < r["rms_err_mm"] < JOB_RMS_MARGIN * JOB_RMS_MM[r["case"]] for r in rows)


def test_cli_writes_tables_and_heat_map(tmp_path, capsys):
    f = tmp_path / "v.yaml"
    f.write_text("variants:\n  nominal: {}\n  gamma x0.8: {scale: {gamma: 0.8}}\n")
    assert main(["robustness", "--cases", "4", "--variants", str(f), "--duration", "2.5", "--jobs", "2",
                 "--executor", "processes", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "| gamma x0.8 |" in out and "| nominal |" in out
    data = json.loads((tmp_path / "out" / "robustness.json").read_text())
    assert [(r["variant"], r["case"]) for r in data["rows"]] == [("nominal", "4"), ("gamma x0.8", "4")]
    assert (tmp_path / "out" / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bad_cases_and_variants(tmp_path, capsys):
    assert main(["robustness", "--cases", "4,7"]) == 2
    assert "unknown case(s) 7" in capsys.readouterr().err
    assert main(["robustness", "--variants", str(tmp_path / "absent.yaml")]) == 2
    assert "no such variant file" in capsys.readouterr().err


def test_model_too_variant_changes_the_model_and_the_pi_feed_forward():
    """model_too: the DOB and the controller get the plant's model values; PI's Kff follows the model."""
    f_vars = [Variant("m 2 kg", {"m": 2.0}, (), True), Variant("m x2", {"m": 2.0})]
    exact, mism = (job_params(P, "pi", v) for v in f_vars)
    assert exact["controller_node"]["m"] == exact["dob_node"]["m"] == exact["plant_node"]["m"] == 2.0
    assert mism["controller_node"]["m"] == mism["dob_node"]["m"] == P["controller_node"]["m"]
    c = exact["controller_node"]
    assert c["pi_Kff"] == pytest.approx(c["alpha"] / (c["gamma"] * c["kv"] * c["Ps"] ** 0.5))


def test_model_too_must_be_a_boolean(tmp_path):
    f = tmp_path / "v.yaml"
    f.write_text("variants:\n  heavy: {set: {m: 2.0}, model_too: 1}\n")
    with pytest.raises(ConfigError, match=r"variant 'heavy': model_too must be true or false"):
        read_variants(f, P)


def test_rig_effect_variants_are_the_rig_like_profile_one_at_a_time():
    """config/robustness_rig.yaml: each effect alone and all of them, at config/rig_like.yaml's values."""
    from eha_control.config import read_overlay

    profile = read_overlay(config_file("rig_like.yaml"))[1]["plant_node"]
    vs = {v.name: v for v in read_variants(config_file("robustness_rig.yaml"), P["plant_node"])}
    assert vs["ideal"].plant == {} and vs["rig-like (all)"].plant == profile
    alone = [v.plant for n, v in vs.items() if n not in ("ideal", "rig-like (all)")]
    assert all(profile[k] == x for plant in alone for k, x in plant.items())
    assert sorted(k for plant in alone for k in plant) == sorted(profile)  # each effect in one variant


def test_a_structure_heavier_than_the_model_is_a_clear_error(tmp_path):
    f = tmp_path / "v.yaml"
    f.write_text("variants:\n  v: {set: {struct_k: 7106.0, struct_m: 0.7}}\n")
    with pytest.raises(ConfigError, match=re.escape("variant 'v': struct_m=0.7 kg must be > 0 and below m=0.5 kg")):
        read_variants(f, P["plant_node"])
