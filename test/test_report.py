"""./eha.sh report: metrics against an independent decoding of the raw messages, figures, damaged bags."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from eha_control.bag.mcap_io import BagWriter, read_bag_info, read_messages
from eha_control.config import load_params
from eha_control.control.paper_cases import case_params
from eha_control.tools.cases import write_trace_bag
from eha_control.tools.report import make_report
from eha_sim.simulate import metrics, simulate

ROOT = Path(__file__).resolve().parent.parent
DURATION_S = 3.0  # long enough for the default 2 s-to-end window
WINDOW = (2.0, 3.0)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eha_control.tools.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """Case 4 and Case 2 offline, as bags (with the true d), plus their traces."""
    d = tmp_path_factory.mktemp("cases")
    out = {}
    for c in ("4", "2"):
        p = case_params(c, load_params())
        tr = simulate(p, DURATION_S)
        bag = d / f"case-{c}.mcap"
        write_trace_bag(tr, bag, p, 1.0 / float(p["controller_node"]["rate_hz"]),
                        float(p["plant_node"]["current_limit"]))
        out[c] = (bag, tr)
    return out


def _raw_errors(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t from the first state [s], x1d - x1 [m]) decoded with mcap_ros2 (not eha_control's reader)."""
    x1, x1d = {}, {}
    first = None
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, channel, _m, msg in reader.iter_decoded_messages(topics=["/eha/state", "/eha/reference"]):
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if channel.topic == "/eha/state":
                first = ns if first is None else first
                x1[ns] = msg.position[0]
            else:
                x1d[ns] = msg.points[0].positions[0]
    keys = sorted(set(x1) & set(x1d))
    return (np.array(keys) - first) * 1e-9, np.array([x1d[k] - x1[k] for k in keys])


def _strict_json(path: Path) -> dict:
    def no_nan(token: str) -> None:
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(path.read_text(), parse_constant=no_nan)


def test_report_rms_equals_independent_computation(cases, tmp_path):
    for c, (bag, tr) in cases.items():
        m, _files = make_report(bag, tmp_path / c)
        assert m["window_s"] == list(WINDOW)
        t, e = _raw_errors(bag)
        sel = (t >= WINDOW[0]) & (t <= WINDOW[1])
        rms = 1e3 * math.sqrt(float(np.mean(e[sel] ** 2)))
        assert m["tracking"]["samples"] == int(sel.sum())
        assert m["tracking"]["rms_err_mm"] == pytest.approx(rms, rel=1e-12)
        assert m["tracking"]["max_err_mm"] == pytest.approx(1e3 * float(np.max(np.abs(e[sel]))), rel=1e-12)
        # ...and equals the simulation's own metric from the trace the bag was written from
        assert m["tracking"]["rms_err_mm"] == pytest.approx(metrics(tr, *WINDOW)["rms_err_mm"], rel=1e-9)
        saved = _strict_json(tmp_path / c / "metrics.json")
        assert saved["tracking"]["rms_err_mm"] == m["tracking"]["rms_err_mm"]


def test_report_contents(cases, tmp_path):
    m4, files = make_report(cases["4"][0], tmp_path / "4")
    m2, _ = make_report(cases["2"][0], tmp_path / "2")
    assert [f.name for f in files] == ["paper.png", "timing.png", "metrics.json", "metrics.md"]
    for f in files[:2]:
        assert f.stat().st_size > 20_000 and f.read_bytes()[:4] == b"\x89PNG"
    assert "RMS" in files[3].read_text() and "dob_node.KP" in files[3].read_text()
    assert m4["case"] == "4" and m2["case"] == "2"
    assert not m4["truncated"] and m4["missing_topics"] == []
    assert m4["disturbance"]["true_d_known"] and m4["disturbance"]["d_err_rel"] < 0.15
    assert m4["control"]["saturated_s"] == 0.0 and 3.0 < m4["control"]["max_abs_u_mA"] < 4.5
    tm = m4["timing"]
    assert tm["rate_hz"] == pytest.approx(1000.0) and tm["dropped_samples"] == 0
    assert tm["period_ms"]["p99"] == pytest.approx(1.0) and "lockstep" in tm["latency_note"]
    assert m4["params"]["dob_node"]["KP"] == pytest.approx(10 * math.pi)
    # the paper's point: the DOB removes most of the Case 2 error (4.3x measured with the flow-term
    # integral K0v, which alone takes Case 2 from 7e-3 to 1e-3 mm; 14x without it)
    assert m2["tracking"]["rms_err_mm"] > 3 * m4["tracking"]["rms_err_mm"]


def test_experiment_layout_of_two_bags(cases, tmp_path):
    """report --vs: experiment.png, the paper's Figs. 10-11 layout, with both runs in each of its five panels
    (position, error, force, d_hat, current) and each run's error figures in the legend."""
    from eha_control.tools.plots import plot_experiment
    from eha_control.tools.report import _lines, compute_metrics, load_run, run_label

    m4, files = make_report(cases["4"][0], tmp_path / "r", vs=cases["2"][0])
    png = tmp_path / "r" / "experiment.png"
    assert png in files and png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"
    runs = {}
    for c in ("4", "2"):
        run = load_run(cases[c][0])
        m, fig = compute_metrics(run)
        runs[run_label(run, m)] = _lines(fig)
    fig = plot_experiment(runs, tmp_path / "direct.png", "two runs")
    assert [a.get_title(loc="left")[:3] for a in fig.axes] == ["(a)", "(b)", "(c)", "(d)", "(e)"]
    for a in fig.axes:
        labels = [str(line.get_label()) for line in a.get_lines()]
        assert all(any(name in lab for lab in labels) for name in ("Case 4", "Case 2")), labels
    rms4 = m4["tracking"]["rms_err_mm"]
    assert any(f"RMS {rms4:.3g} mm" in str(line.get_label()) for line in fig.axes[1].get_lines())


def test_report_truncated_bag(cases, tmp_path):
    src = cases["4"][0]
    cut = tmp_path / "cut.mcap"
    data = src.read_bytes()
    cut.write_bytes(data[: int(0.6 * len(data))])  # the recorder killed mid-file
    r = _cli("report", str(cut), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "truncated" in r.stdout and "last complete chunk" in r.stdout
    m = _strict_json(tmp_path / "rep" / "metrics.json")
    full = read_bag_info(src)["topics"]["/eha/state"]["count"]
    assert m["truncated"] and 0 < m["timing"]["state_samples"] < full
    assert (tmp_path / "rep" / "paper.png").exists() and (tmp_path / "rep" / "timing.png").exists()


def _copy_without(src: Path, dst: Path, drop: set[str], log_shift: dict[str, int] | None = None,
                  skip_states: set[int] | None = None) -> None:
    """Copy a bag minus some topics; optionally shift log times per topic and drop some state samples."""
    info = read_bag_info(src)
    shift = log_shift or {}
    with BagWriter(dst) as out:
        for topic, entry in info["topics"].items():
            if topic not in drop:
                out.add_topic(topic, entry["type"])
        k = -1
        for topic, _type, log, data in read_messages(src, raw=True):
            if topic in drop:
                continue
            if topic == "/eha/state":
                k += 1
            if skip_states and k in skip_states and topic in ("/eha/state", "/eha/valve_current",
                                                              "/eha/disturbance_estimate"):
                continue
            out.write(topic, data, log + shift.get(topic, 0))


def test_report_missing_topics(cases, tmp_path):
    src = cases["4"][0]
    full, _ = make_report(src, tmp_path / "full")
    no_u = tmp_path / "no_u.mcap"
    _copy_without(src, no_u, {"/eha/valve_current", "/eha/applied_current", "/eha/disturbance_estimate"})
    r = _cli("report", str(no_u), "--out", str(tmp_path / "no_u"))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "missing /eha/valve_current" in r.stdout and "missing /eha/disturbance_estimate" in r.stdout
    m = _strict_json(tmp_path / "no_u" / "metrics.json")
    assert m["control"]["max_abs_u_mA"] is None
    assert m["tracking"]["rms_err_mm"] == full["tracking"]["rms_err_mm"]  # the error needs no current
    assert (tmp_path / "no_u" / "paper.png").exists()

    no_state = tmp_path / "no_state.mcap"
    _copy_without(src, no_state, {"/eha/state"})
    r = _cli("report", str(no_state), "--out", str(tmp_path / "no_state"))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "missing /eha/state" in r.stdout
    m = _strict_json(tmp_path / "no_state" / "metrics.json")
    assert m["tracking"]["rms_err_mm"] is None and m["control"]["max_abs_u_mA"] == pytest.approx(
        full["control"]["max_abs_u_mA"])
    assert (tmp_path / "no_state" / "paper.png").exists() and (tmp_path / "no_state" / "timing.png").exists()


def test_report_not_a_bag(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap file\n")
    for path in (bad, tmp_path / "absent.mcap"):
        r = _cli("report", str(path))
        assert r.returncode == 2 and "cannot read" in r.stderr and "Traceback" not in r.stderr


def test_report_latency_and_dropped_samples(cases, tmp_path):
    """A bag with recorder-clock log times (no /clock): latency from receive times; gaps are dropped samples."""
    src = cases["4"][0]
    rt = tmp_path / "rt.mcap"
    us = 1000
    _copy_without(src, rt, {"/clock"}, log_shift={"/eha/state": 100 * us, "/eha/valve_current": 400 * us},
                  skip_states={500, 501, 502})
    m, _ = make_report(rt, tmp_path / "rt")
    tm = m["timing"]
    assert m["log_time_base"] == "recorder clock"
    assert tm["dropped_samples"] == 3 and tm["period_ms"]["max"] == pytest.approx(4.0)
    lat = tm["latency_ms"]
    assert lat["state receipt to next valve receipt"]["p50"] == pytest.approx(0.3)
    assert lat["sample age at valve receipt"]["p50"] == pytest.approx(0.4)
    assert tm["states_without_valve"] == 0 and tm["late_periods"] == 1
