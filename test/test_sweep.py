"""Sweeps: Monte Carlo robustness on Dask or a process pool, failures reported, seeded equality, tune."""
from __future__ import annotations

import json
import os

import pytest

from eha_control.config import ConfigError, load_params
from eha_control.tools.cli import main
from eha_control.tools.executor import ExecutorSpec, run_all
from eha_control.tools.montecarlo import draw_sample, read_ranges
from eha_control.tools.tune import design_rejection, read_space, with_values

P = load_params()
RANGES = """velocity: estimator
ranges:
  alpha: {uniform: [0.8, 1.2], scale: true, why: "bulk modulus"}
  valve_null: {normal: [0.0, 0.1], why: "null bias"}
"""
SAMPLES, DURATION = "3", "2.5"  # a few short samples: behaviour, not figures


def _mc(tmp_path, name: str, *executor: str) -> dict:
    f = tmp_path / "ranges.yaml"
    f.write_text(RANGES)
    out = tmp_path / name
    rc = main(["robustness", "--samples", SAMPLES, "--seed", "7", "--cases", "4", "--duration", DURATION,
               "--variants", str(f), "--out", str(out), *executor])
    assert rc == 0
    return json.loads((out / "robustness_mc.json").read_text())


@pytest.fixture(scope="module")
def dask_two(tmp_path_factory):
    """A 2-worker LocalCluster sweep's JSON."""
    return _mc(tmp_path_factory.mktemp("mc"), "dask2", "--executor", "dask", "--jobs", "2")


def test_two_worker_local_cluster_sweep(dask_two):
    rows, summary = dask_two["rows"], dask_two["summary"]
    assert [r["sample"] for r in rows] == [0, 1, 2] and all(not r["failed"] and not r["diverged"] for r in rows)
    assert summary[0]["samples"] == 3 and summary[0]["unstable_share"] == 0.0
    p50, p95, top = summary[0]["rms_mm"]
    assert 0.0 < p50 <= p95 <= top == max(r["rms_err_mm"] for r in rows)
    assert "LocalCluster, 2 worker" in dask_two["timing"]["executor"]


def test_table_is_the_same_on_any_executor_and_worker_count(tmp_path, dask_two):
    for name, ex in (("proc1", ("--executor", "processes", "--jobs", "1")),
                     ("proc2", ("--executor", "processes", "--jobs", "2"))):
        got = _mc(tmp_path, name, *ex)
        assert got["rows"] == dask_two["rows"] and got["summary"] == dask_two["summary"]


def test_sample_depends_on_seed_and_index_only():
    ranges = read_ranges(_write_ranges(RANGES), P["plant_node"])
    a = draw_sample(ranges, P["plant_node"], 7, 2)
    assert a == draw_sample(ranges, P["plant_node"], 7, 2) != draw_sample(ranges, P["plant_node"], 7, 3)
    assert set(a) == {"alpha", "valve_null", "noise_seed"} and 0.8 <= a["alpha"] / P["plant_node"]["alpha"] <= 1.2


def _write_ranges(text: str, path=None) -> str:
    import tempfile

    fd, name = tempfile.mkstemp(suffix=".yaml") if path is None else (None, str(path))
    if fd is not None:
        os.close(fd)
    with open(name, "w") as f:
        f.write(text)
    return name


def raise_on_two(x: int) -> int:
    """A job that fails for 2 (module level: workers import it)."""
    if x == 2:
        raise ValueError("sample 2 is bad")
    return x * 10


def die_on_one(x: int) -> int:
    """A job whose worker process dies for 1."""
    if x == 1:
        os._exit(3)
    return x * 10


@pytest.mark.parametrize("kind", ["processes", "dask"])
def test_a_failing_job_is_retried_once_then_reported_not_lost(kind):
    out = run_all(raise_on_two, [0, 1, 2, 3], ExecutorSpec(kind, 2))
    assert [o.value for o in out] == [0, 10, None, 30]
    assert out[2].error == "ValueError: sample 2 is bad" and out[2].attempts == 2
    assert all(o.ok for i, o in enumerate(out) if i != 2)


def test_a_dead_worker_is_retried_once_then_reported():
    out = run_all(die_on_one, [0, 1, 2, 3], ExecutorSpec("processes", 2))
    assert [o.value for o in out] == [0, None, 20, 30]
    assert out[1].error == "RuntimeError: its worker process died" and out[1].attempts == 2


def test_cli_reports_a_failed_sample_in_the_table(tmp_path, capsys, monkeypatch):
    import eha_control.tools.robustness as rb

    def failing(jobs_run, jobs, spec, what="job"):
        outs = run_all(rb.run_job, jobs, ExecutorSpec("processes", 1))
        from eha_control.tools.executor import Outcome

        return [Outcome(None, "RuntimeError: its worker process died", 2) if j[1].name == "1" else o
                for j, o in zip(jobs, outs, strict=True)]

    monkeypatch.setattr("eha_control.tools.robustness.run_all", failing)
    f = _write_ranges(RANGES, tmp_path / "r.yaml")
    rc = main(["robustness", "--samples", SAMPLES, "--cases", "4", "--duration", DURATION, "--variants", f,
               "--out", str(tmp_path / "o"), "--executor", "processes"])
    out = capsys.readouterr().out
    assert rc == 1 and "| 4 | 3 | 1 | 0.0 % |" in out
    assert "failed after a retry: sample 1 case 4: RuntimeError: its worker process died" in out
    rows = json.loads((tmp_path / "o" / "robustness_mc.json").read_text())["rows"]
    assert [r["sample"] for r in rows] == [0, 1, 2] and rows[1]["failed"]


@pytest.mark.parametrize("body, needle", [
    ("  alpah: {uniform: [0.8, 1.2], scale: true, why: x}\n", "unknown plant parameter 'alpah' (did you mean"),
    ("  alpha: {uniform: [1.2, 0.8], scale: true, why: x}\n", "alpha: uniform needs low <= high"),
    ("  alpha: {uniform: [0.8, 1.2], scale: true}\n", "alpha: needs 'why:'"),
    ("  alpha: {gauss: [1.0, 0.1], why: x}\n", "expected one of uniform | normal"),
    ("  valve_null: {normal: [0.0, -1.0], why: x}\n", "normal needs a std >= 0"),
    ("  valve_null: {uniform: [0.0, 50.0], why: x}\n", "reaches outside its range [-10, 10] mA"),
    ("  valve_null: {uniform: [0.0, 0.1], scale: true, why: x}\n", "scale must be true or false"),
])
def test_bad_ranges_are_one_line_and_exit_2(tmp_path, capsys, body, needle):
    from test_cli_errors import _fails

    f = _write_ranges("ranges:\n" + body, tmp_path / "r.yaml")
    _fails(["robustness", "--samples", "2", "--variants", f, "--out", str(tmp_path / "o")], capsys, needle)


def test_bad_objective_and_executor_are_one_line_and_exit_2(capsys):
    from test_cli_errors import _fails

    _fails(["tune", "--objective", "p50"], capsys, "--objective: invalid choice: 'p50'", "--help")
    _fails(["robustness", "--samples", "2", "--executor", "threads"], capsys, "--executor: invalid choice")
    _fails(["tune", "--seed", "3", "--holdout-seed", "3"], capsys, "--holdout-seed must differ from --seed")


def test_search_space_bounds_must_lie_within_the_specs(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("space:\n  K3: {section: controller_node, low: 1.0, high: 2.0e+6, log: true, why: x}\n")
    with pytest.raises(ConfigError, match=r"K3: \[1, 2e\+06\] reaches outside its range \[0, 1e\+06\] 1/s"):
        read_space(f)
    f.write_text("space:\n  K3: {section: dob_node, low: 1.0, high: 2.0, why: x}\n")
    with pytest.raises(ConfigError, match="K3: not a parameter of dob_node"):
        read_space(f)


def test_an_unstable_design_is_rejected_before_simulation():
    from eha_control.config import config_file

    space = read_space(config_file("tune.yaml"))
    assert design_rejection(P, "4") is None  # the shipped design
    bad = with_values(P, space, {d.name: P[d.sections(P)[0]][d.name] for d in space} | {"K1v": 20.0, "K0v": 5.0e4})
    assert bad["controller_node"]["K0v"] == 5.0e4 and bad["dob_node"]["KP"] == P["dob_node"]["KP"]
    assert design_rejection(bad, "4") is not None


def test_tune_writes_an_overlay_run_takes_and_resumes_its_study(tmp_path, capsys):
    import optuna

    f = _write_ranges(RANGES, tmp_path / "r.yaml")
    db = f"sqlite:///{tmp_path / 'study.db'}"
    out = tmp_path / "tuned.yaml"
    argv = ["tune", "--trials", "2", "--samples", "2", "--duration", DURATION, "--ranges", f, "--storage", db,
            "--executor", "processes", "--jobs", "2", "--out", str(out)]
    assert main(argv) == 0 and main(argv) == 0
    text = capsys.readouterr().out
    assert "| shipped defaults | 2 |" in text and "| tuned | 2 |" in text
    study = optuna.load_study(study_name="eha_tune", storage=db)
    assert len(study.trials) == 4 and study.trials[0].params["K3"] == P["controller_node"]["K3"]
    assert len({tuple(sorted(t.params.items())) for t in study.trials}) == 4  # the resumed study did not repeat
    tuned = load_params(out)  # what ./eha.sh run --params takes
    assert tuned["controller_node"]["K3"] == study.best_trial.params["K3"]
    assert tuned["dob_node"]["KP"] == tuned["controller_node"]["KP"] == study.best_trial.params["KP"]
