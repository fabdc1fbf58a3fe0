"""./eha.sh replay: the open-loop re-run (bit-exact on a lockstep bag, DOB bandwidth change as the error
transfer function predicts) and replay_node over real DDS (loopback, this run's ROS_DOMAIN_ID)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock

from eha_control.bag.mcap_io import message_class, read_attachments, read_bag_info, read_messages
from eha_control.config import load_params, write_params
from eha_control.control.observer import error_tf
from eha_control.control.paper_cases import case_params
from eha_control.nodes.qos import EHA_QOS
from eha_control.tools.cases import write_trace_bag
from eha_control.tools.replay import rerun, write_rerun_bag
from eha_control.tools.report import make_report
from eha_sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
LOCKSTEP_S = 1.0
TF_BAG_S = 4.0
TF_FROM_S = 1.0  # the slowest DOB pole of the 0.5x bandwidth decays by e^-7 in 1 s
TF_FREQS_HZ = (1.0, 3.0, 5.0)  # the reference and the first odd harmonics of d (friction, pendulum)


def _cli(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eha_control.tools.cli", *args], env=ENV, capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    bag = tmp_path_factory.mktemp("lockstep") / "run.mcap"
    r = _cli("run", "--case", "4", "--duration", str(LOCKSTEP_S), "--record", str(bag))
    assert r.returncode == 0, r.stderr + r.stdout
    return bag


@pytest.fixture(scope="module")
def case4(tmp_path_factory):
    """Offline Case 4 bag with the true disturbance d, its parameters and trace."""
    p = case_params("4", load_params())
    tr = simulate(p, TF_BAG_S)
    bag = tmp_path_factory.mktemp("case4") / "case-4.mcap"
    write_trace_bag(tr, bag, p, 1.0 / float(p["controller_node"]["rate_hz"]), float(p["plant_node"]["current_limit"]))
    return bag, p, tr


def test_rerun_unchanged_reproduces_lockstep_bag(lockstep_bag):
    res = rerun(lockstep_bag)
    c = res.compare
    n = read_bag_info(lockstep_bag)["topics"]["/eha/state"]["count"]
    # A sample lost at start-up is resent by the plant after 0.5 s (docs/design.md "Lockstep"): the bag then
    # holds it twice (1 of 4 fresh-clone suites), and the re-run answers it once, as the DOB does.
    unique = n - res.skipped["duplicate"]
    assert c["states"] == n and unique >= LOCKSTEP_S * 1000 and res.skipped["duplicate"] <= 2
    assert c["d_hat_matched"] == unique and c["u_matched"] >= unique
    assert c["d_hat_max_abs_diff_N"] == 0.0  # bit-exact: same core calls, same inputs, same order
    assert c["u_max_abs_diff_mA"] == 0.0
    # the flow-gain estimate the controller reported (1 Hz, every digit) is the re-run's at the same state
    assert c["theta_recorded"] >= LOCKSTEP_S - 1 and c["theta_matched"] == c["theta_recorded"]
    assert c["theta_max_abs_diff"] == 0.0


def test_rerun_bag_in_contract(lockstep_bag, tmp_path):
    res = rerun(lockstep_bag)
    out = tmp_path / "rerun.mcap"
    counts = write_rerun_bag(lockstep_bag, res, out)
    info, src = read_bag_info(out), read_bag_info(lockstep_bag)["topics"]
    n = res.compare["states"] - res.skipped["duplicate"]  # a resent start-up sample is answered once
    for topic in ("/eha/disturbance_estimate", "/eha/valve_current"):  # re-computed, one per state
        assert counts[topic] == info["topics"][topic]["count"] == n, topic
    for topic in ("/eha/state", "/eha/reference", "/clock"):  # copied
        assert counts[topic] == info["topics"][topic]["count"] == src[topic]["count"], topic
    for topic in ("/eha/disturbance_estimate", "/eha/valve_current"):  # the recorded ones, kept for comparison
        assert info["topics"]["/eha/recorded" + topic[4:]]["count"] == src[topic]["count"], topic
    assert info["profile"] == "ros2" and "params.yaml" in read_attachments(out)
    assert float(info["metadata"]["eha_rerun"]["u_max_abs_diff_mA"]) == 0.0
    u_new = [m.msg.data for m in read_messages(out, topics=["/eha/valve_current"])]
    u_rec = [m.msg.data for m in read_messages(lockstep_bag, topics=["/eha/valve_current"])]
    if not res.skipped["duplicate"]:
        assert u_new == u_rec
    else:  # the controller answered the resent sample again: the same value, once more
        assert len(u_rec) - len(u_new) <= res.skipped["duplicate"] and set(u_new) == set(u_rec)
    # the report reads the re-run bag like any other, with the same tracking numbers
    a, _ = make_report(lockstep_bag, tmp_path / "a")
    b, _ = make_report(out, tmp_path / "b")
    assert a["tracking"] == b["tracking"] and a["control"]["max_abs_u_mA"] == b["control"]["max_abs_u_mA"]


def _fourier(t: np.ndarray, y: np.ndarray, f_hz: float) -> complex:
    return complex(np.sum(y * np.exp(-2j * math.pi * f_hz * t)))


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_rerun_dob_bandwidth_change_follows_error_tf(case4, tmp_path, scale):
    """Scale the DOB bandwidth by `scale` (KP * s, KI * s^2: same damping). With d~ = H(s) d, the change
    of d_hat is d_hat' - d_hat = (H - H') d: predicted from the derived error_tf and the plant's true d
    (in the bag), measured by re-running the observer code. Non-circular: the prediction never runs it."""
    bag, p, _tr = case4
    dob = p["dob_node"]
    kp, ki, m = float(dob["KP"]), float(dob["KI"]), float(dob["m"])
    overlay = tmp_path / "dob.yaml"
    write_params({"dob_node": {"KP": kp * scale, "KI": ki * scale**2}}, overlay)
    base, new = rerun(bag), rerun(bag, overlay)
    assert new.params["dob_node"]["KP"] == kp * scale and new.params["controller_node"] == base.params[
        "controller_node"]
    t = (np.array(base.stamps_ns) - base.stamps_ns[0]) * 1e-9
    d = np.array([m_.msg.wrench.force.x for m_ in read_messages(bag, topics=["/eha/sim/disturbance"])])
    change = np.array(new.d_hat) - np.array(base.d_hat)
    sel = t >= TF_FROM_S
    for f in TF_FREQS_HZ:
        w = 2 * math.pi * f
        measured = _fourier(t[sel], change[sel], f) / _fourier(t[sel], d[sel], f)
        predicted = error_tf(kp, ki, m, w) - error_tf(kp * scale, ki * scale**2, m, w)
        assert abs(measured) == pytest.approx(abs(predicted), rel=0.04), f
        assert abs(math.degrees(np.angle(measured / predicted))) < 3.0, f
    # the estimate itself: |d - d_hat| at 3 Hz is |H| d within a few per cent for each bandwidth
    for res, k in ((base, 1.0), (new, scale)):
        err = d - np.array(res.d_hat)
        ratio = abs(_fourier(t[sel], err[sel], 3.0) / _fourier(t[sel], d[sel], 3.0))
        assert ratio == pytest.approx(abs(error_tf(kp * k, ki * k * k, m, 6 * math.pi)), rel=0.05)


def test_rerun_cli_overlay_and_truncated(lockstep_bag, tmp_path):
    overlay = tmp_path / "vsc.yaml"
    write_params({"controller_node": {"d_tilde_max": 10.0}}, overlay)
    out = tmp_path / "vsc.mcap"
    r = _cli("replay", str(lockstep_bag), "--rerun", "--params", str(overlay), "--record", str(out))
    assert r.returncode == 0, r.stderr
    assert "changed: controller_node.d_tilde_max: 5.0 -> 10.0" in r.stdout
    assert "d_hat vs recorded" in r.stdout and "max |diff| 0 N" in r.stdout  # the DOB is untouched
    assert "params.yaml" in read_attachments(out)
    assert "d_tilde_max: 10.0" in read_attachments(out)["params.yaml"][1].decode()

    cut = tmp_path / "cut.mcap"
    data = lockstep_bag.read_bytes()
    cut.write_bytes(data[: int(0.6 * len(data))])
    res = rerun(cut)
    assert 0 < res.compare["states"] < read_bag_info(lockstep_bag)["topics"]["/eha/state"]["count"]
    assert res.compare["d_hat_max_abs_diff_N"] == 0.0 and res.compare["u_max_abs_diff_mA"] == 0.0
    r = _cli("replay", str(cut), "--rerun", "--record", str(tmp_path / "cut-rerun.mcap"))
    assert r.returncode == 0 and "truncated" in r.stdout and "Traceback" not in r.stderr, r.stderr
    r = _cli("replay", str(tmp_path / "absent.mcap"))
    assert r.returncode == 2 and "no such bag" in r.stderr


def _replay(lockstep_bag, tmp_path, rate: float) -> tuple[dict, list, dict, float]:
    """replay_node over the lockstep bag at `rate`, a test node receiving: (received, topics, summary, bag span)."""
    topics = ["/eha/state", "/eha/disturbance_estimate"]
    info = read_bag_info(lockstep_bag)
    rclpy.init()
    node = rclpy.create_node("replay_test")
    got: dict[str, list] = {t: [] for t in [*topics, "/clock"]}

    def sub(topic: str, cls: type) -> None:
        node.create_subscription(cls, topic, lambda data: got[topic].append((time.monotonic(), data)), EHA_QOS,
                                 raw=True)

    for t in topics:
        sub(t, message_class(info["topics"][t]["type"]))
    sub("/clock", Clock)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    summary = tmp_path / "replay.json"
    proc = subprocess.Popen([str(BIN / "replay_node"), "--ros-args", "-p", f"bag:={lockstep_bag}",
                             "-p", f"rate:={rate}", "-p", f"topics:={','.join(topics)}",
                             "-p", "wait_for_subscribers:=1", "-p", f"summary_path:={summary}"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60.0
        want = {t: info["topics"][t]["count"] for t in topics}
        while time.monotonic() < deadline and any(len(got[t]) < n for t, n in want.items()):
            ex.spin_once(timeout_sec=0.05)
        drain = time.monotonic() + 0.5  # the last /clock may still be in flight
        while time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.05)
        assert proc.wait(timeout=10) == 0, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.shutdown()
    logs = [log for _tp, _ty, log, _d in read_messages(lockstep_bag, topics=topics, raw=True)]
    return got, topics, json.loads(summary.read_text()), (max(logs) - min(logs)) * 1e-9


def test_replay_node_publishes_recorded_bytes_and_clock(lockstep_bag, tmp_path):
    rate = 0.5
    got, topics, s, span = _replay(lockstep_bag, tmp_path, rate)
    for t in topics:
        recorded = [data for _tp, _ty, _log, data in read_messages(lockstep_bag, topics=[t], raw=True)]
        assert [bytes(d) for _w, d in got[t]] == recorded, t  # the recorded CDR, unchanged, in order
    clock = [deserialize_message(d, Clock).clock for _w, d in got["/clock"]]
    ns = [c.sec * 10**9 + c.nanosec for c in clock]
    assert ns == sorted(ns) and len(ns) > 0.9 * LOCKSTEP_S * 1000  # ~ one /clock per bag millisecond
    logs = [log for _tp, _ty, log, _d in read_messages(lockstep_bag, topics=topics, raw=True)]
    assert ns[-1] == max(logs)
    assert s["bag_span_s"] == pytest.approx(span)
    assert s["wall_s"] >= span / rate  # paced by absolute deadlines: never faster than the recording


@pytest.mark.timing
def test_replay_node_keeps_the_recorded_timing(lockstep_bag, tmp_path):
    """Pacing as received: within 20 % (sender) and 40 % (receiver) of the recorded span over the rate.
    Slower than recorded: at 1 kHz x 3 topics a faster replay is CPU-bound on 2 cores (measured
    0.70 s for 0.5 s at rate 2 under CI load), which would test the machine, not the pacing."""
    rate = 0.5
    got, _topics, s, span = _replay(lockstep_bag, tmp_path, rate)
    assert s["wall_s"] == pytest.approx(span / rate, rel=0.2)
    recv = got["/eha/state"]
    assert recv[-1][0] - recv[0][0] == pytest.approx(span / rate, rel=0.4)


def test_identify_a_lockstep_bag_and_rerun_with_its_model(lockstep_bag, tmp_path, capsys):
    """./eha.sh identify on a recorded lockstep bag writes an overlay replay --rerun takes, and its estimates
    are the plant's: the lockstep plant integrates the model (7) with the same RK4 and the held current the
    bag records, so the data are the model's own and each 95 % interval (the solver's resolution at least)
    holds the plant's value."""
    from eha_control.bag.metrics import bag_params
    from eha_control.tools.cli import main
    from eha_control.tools.identify import ALL, fit, signals

    ov = tmp_path / "model.yaml"
    assert main(["identify", str(lockstep_bag), "--out", str(ov)]) == 0
    out = capsys.readouterr().out
    assert "| m [kg] |" in out and ov.is_file() and ov.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    sig, params, dt = signals(lockstep_bag, None)
    plant = bag_params(lockstep_bag, read_bag_info(lockstep_bag))[0]["plant_node"]
    est = fit(sig, params, dt).estimates
    truth = {n: float(plant[n]) for n in ALL if n != "G"} | {"G": float(plant["gamma"]) * float(plant["kv"])}
    for name, v in truth.items():
        e = est[name]
        assert e.identifiable and e.ci95[0] <= v <= e.ci95[1], (name, e.value, e.ci95, v)
    model = yaml.safe_load(ov.read_text())["controller_node"]["ros__parameters"]
    for name in ("m", "gamma"):  # the overlay writes 6 significant digits
        assert model[name] == pytest.approx(float(plant[name]), rel=1e-5), name
    res = rerun(lockstep_bag, ov)
    assert res.compare["states"] > 0 and res.compare["u_samples"] > 0
