"""The node suite over real DDS: real processes, loopback only, this test run's own ROS_DOMAIN_ID."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
import rclpy
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from eha_control.bag.metrics import chain_rows, tracking_metrics
from eha_control.config import load_params, write_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.paper_cases import case_params
from eha_control.control.reference import jerk_from_points
from eha_control.nodes.plant_node import LOCKSTEP_RETRY_S
from eha_control.nodes.qos import EHA_QOS
from eha_control.tools.graph import node_pid, plant_started
from eha_sim.simulate import metrics, simulate

BIN = Path(sys.executable).parent
LOCKSTEP_S = (6.0, 6.0)  # two lockstep runs, long enough for the RMS over 2-6 s
STALL_S = LOCKSTEP_RETRY_S + 0.3  # a node's stall in the second run: past the plant's lockstep retry time [s]
STALL_AFTER_S = 0.5  # ... this long after the plant started (mid-run: lockstep runs at most ~2.5x real time) [s]
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _cli(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eha_control.tools.cli", *args], env=ENV, capture_output=True,
                          text=True, timeout=timeout, cwd=Path(__file__).resolve().parent.parent)


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    """Two lockstep runs of Case 4; in the second the controller process stalls (SIGSTOP) longer than the
    plant's retry time: the plant resends its sample, DOB and reference resend their answers, and the
    controller answers the sample once."""
    d = tmp_path_factory.mktemp("lockstep")
    out = []
    for i, duration in enumerate(LOCKSTEP_S):
        bag = d / f"run{i}.mcap"
        if i == 0:
            r = _cli("run", "--case", "4", "--duration", str(duration), "--record", str(bag))
        else:
            r = _stalled_run(bag, duration, "controller_node")
        assert r.returncode == 0, r.stderr + r.stdout
        out.append((bag, json.loads((d / f"run{i}.d" / "summary.json").read_text()), r.stdout))
    plant = json.loads((d / "run1.d" / "plant_node.json").read_text())
    assert plant["counts"]["retries"] >= 1  # the stall made the plant resend
    return out


def _stalled_run(bag: Path, duration: float, victim: str) -> subprocess.CompletedProcess:
    """`eha.sh run` with `victim` stopped for STALL_S once the plant has started (its info line)."""
    cmd = [sys.executable, "-m", "eha_control.tools.cli", "run", "--case", "4", "--duration", str(duration),
           "--record", str(bag), "--log-level", "info"]
    run_dir = bag.parent / (bag.stem + ".d")
    with subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=Path(__file__).resolve().parent.parent) as proc:
        t_end = time.monotonic() + START_GUARD_S  # a hang guard, not a timing bound
        while not plant_started(run_dir):
            assert proc.poll() is None and time.monotonic() < t_end, "the lockstep graph did not start"
            time.sleep(0.05)
        pid = node_pid(run_dir, victim)
        assert pid is not None, f"no {victim} process of {run_dir}"
        time.sleep(STALL_AFTER_S)
        os.kill(pid, signal.SIGSTOP)
        time.sleep(STALL_S)
        os.kill(pid, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=240.0)
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def test_lockstep_matches_offline_case4(lockstep_runs):
    offline = metrics(simulate(case_params("4", load_params()), 6.0))
    bag, summary, _ = lockstep_runs[0]
    m = tracking_metrics(bag, 2.0, 6.0)
    assert m["rms_err_mm"] == pytest.approx(offline["rms_err_mm"], rel=0.05)
    for (_bag, summary, _), duration in zip(lockstep_runs, LOCKSTEP_S):
        assert summary["sim_time_s"] >= duration


def test_lockstep_deterministic(lockstep_runs):
    """Same numbers, run after run (a lockstep retry resends identical answers: counted once)."""
    a, b = (chain_rows(bag) for bag, _, _ in lockstep_runs)
    assert len(a["/eha/state"]) > 6000 and len(b["/eha/state"]) > 6000  # one state per period, unique stamps
    for t in a:  # the first difference, not a diff of 6000 rows (which pytest takes minutes to compute)
        k = next((i for i, (x, y) in enumerate(zip(a[t], b[t])) if x != y), min(len(a[t]), len(b[t])))
        assert len(a[t]) == len(b[t]) == k, f"{t}: rows {len(a[t])} / {len(b[t])}, first difference at {k}: " \
            f"{a[t][k:k + 3]} / {b[t][k:k + 3]}"


def test_recorder_lost_nothing(lockstep_runs):
    for _bag, summary, stdout in lockstep_runs:
        assert summary["published"], "no publisher counts"
        for topic, n in summary["published"].items():
            assert summary["bag_counts"].get(topic, 0) == n, topic
        assert "RMS" in stdout and "bag:" in stdout


# --- a single controller node, driven by this test ------------------------------------------------

# the controller's last line in its constructor: from here on it spins (services answered within a period)
CONSTRUCTED = "damping gains designed for the model"
START_GUARD_S = 300.0  # a hang guard, not a timing bound: a starved 2-core machine is slow, not wrong


class Output:
    """A node process' combined output, read by a thread (the pipe never fills), searchable."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, what: str) -> float:
        """Seconds until a line contains `what`; fails if the process exits first (with its output)."""
        t0 = time.monotonic()
        while not any(what in line for line in self.lines):
            alive = self.proc.poll() is None or self.thread.is_alive()
            assert alive, f"exited ({self.proc.returncode}):\n{self.text()}"
            assert time.monotonic() - t0 < START_GUARD_S, f"no {what!r} after {START_GUARD_S} s:\n{self.text()}"
            time.sleep(0.02)
        return time.monotonic() - t0


def _start_controller(tmp_path: Path, **overrides) -> tuple[subprocess.Popen, Output, str, Path]:
    """A controller_node process with config/eha.yaml's section and `overrides`, once constructed:
    (process, its output, node name, summary path).

    A name of its own: a controller_node killed by an earlier test stays in the DDS graph until its
    lease expires, and a service client that matched that one first waits for a reply forever."""
    name = f"controller_node_{uuid.uuid4().hex[:8]}"
    pfile, summary = tmp_path / "p.yaml", tmp_path / "ctl.json"
    write_params({name: {**load_params()["controller_node"], **overrides}}, pfile)
    proc = subprocess.Popen([str(BIN / "controller_node"), "--ros-args", "-r", f"__node:={name}",
                             "--params-file", str(pfile), "-p", f"summary_path:={summary}"], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = Output(proc)
    out.wait_for(CONSTRUCTED)
    return proc, out, name, summary


@pytest.fixture()
def controller(tmp_path):
    proc, _out, name, summary = _start_controller(tmp_path, K1v=90.0, lockstep=True)  # K1v: from the file
    rclpy.init()
    node = rclpy.create_node("test_driver")
    yield proc, node, summary, name
    node.destroy_node()
    rclpy.shutdown()
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _call(node, cli, req):
    """A service call as the shell tools make it (`remote.call`: sent again until answered, the first response
    can be lost right after discovery; 1 of about 5 fresh-clone suites lost a first get_parameters call)."""
    from eha_control.tools.remote import call

    return call(node, cli, req, wait=10.0)  # its own wait: a CLI test in this process may leave the tools' at 1 s


def _dbl(name: str, v: float) -> Parameter:
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v))


def test_realtime_live_model_change_is_designed_off_the_loop(tmp_path):
    """Realtime: a live change of the model is accepted at once, designed in the worker process, and
    the new damping reaches the loop (diagnostics) without a missed step being needed for it."""
    from diagnostic_msgs.msg import DiagnosticArray

    params = load_params()
    # the design worker at nice 0: at its default 19 beside two busy loops it had not finished in 60 s
    proc, out, name, _ = _start_controller(tmp_path, lockstep=False, rt_priority=0, nice=0, design_nice=0)
    rclpy.init()
    node = rclpy.create_node("test_driver_rt")
    diag: dict[str, str] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == "eha/controller":
                diag.clear()
                diag.update({kv.key: kv.value for kv in st.values})
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    try:
        sset = node.create_client(SetParameters, f"/{name}/set_parameters")
        assert sset.wait_for_service(timeout_sec=30)
        r = _call(node, sset, SetParameters.Request(parameters=[_dbl("m", 1.0)])).results[0]
        assert r.successful, r.reason
        want = controller_gains({**params["controller_node"], "lockstep": False, "m": 1.0}, 1e-3)[1]  # as it runs
        t_end = time.monotonic() + START_GUARD_S  # a hang guard
        while not (diag.get("designs") == "1" and float(diag["Kd3"]) == want.Kd3 and float(diag["Kd2"]) == want.Kd2):
            rclpy.spin_once(node, timeout_sec=0.1)
            assert time.monotonic() < t_end and proc.poll() is None, f"design never arrived: {diag}"
        assert diag["design_failures"] == "0" and diag["gain_updates"] == "1"
    finally:
        node.destroy_node()
        rclpy.shutdown()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        out.thread.join(timeout=10)
    text = out.text()
    assert proc.returncode == 0, text
    assert "designing the damping for the new model" in text and "damping gains designed for the model" in text


def test_a_stop_during_a_live_design_does_not_wait_for_it(tmp_path):
    """SIGINT while the design worker is busy: the node exits at once (exit 0), the worker is terminated."""
    proc, out, name, _ = _start_controller(tmp_path, lockstep=False, rt_priority=0, nice=0)
    rclpy.init()
    node = rclpy.create_node("test_driver_stop")
    try:
        sset = node.create_client(SetParameters, f"/{name}/set_parameters")
        r = _call(node, sset, SetParameters.Request(parameters=[_dbl("m", 1.0)])).results[0]
        assert r.successful, r.reason
        out.wait_for("designing the damping for the new model")
    finally:
        node.destroy_node()
        rclpy.shutdown()
    proc.send_signal(signal.SIGINT)  # the spawned worker is still importing or designing (seconds at nice 19)
    assert proc.wait(timeout=30) == 0, out.text()
    out.thread.join(timeout=10)
    assert "damping gains designed for the model: Kd3 -300" not in out.text()  # m = 1 kg's design never came


def test_params_loaded_rejected_and_live_change(controller):
    proc, node, _, name = controller
    get = node.create_client(GetParameters, f"/{name}/get_parameters")
    sset = node.create_client(SetParameters, f"/{name}/set_parameters")
    res = _call(node, get, GetParameters.Request(names=["K1v", "K3"]))
    assert res.values[0].double_value == 90.0
    assert res.values[1].double_value == load_params()["controller_node"]["K3"]
    # out of range, non-finite, inconsistent (Am not Hurwitz): rejected with a reason
    for bad in (_dbl("K3", -1.0), _dbl("K1", float("nan")), _dbl("K0", 1e11)):
        r = _call(node, sset, SetParameters.Request(parameters=[bad])).results[0]
        assert not r.successful and r.reason, bad.name
    # accepted gain change takes effect on the next step
    sub_u: list[float] = []
    node.create_subscription(Float64, "/eha/valve_current", lambda m: sub_u.append(m.data), EHA_QOS)
    pubs = (node.create_publisher(JointState, "/eha/state", EHA_QOS),
            node.create_publisher(WrenchStamped, "/eha/disturbance_estimate", EHA_QOS),
            node.create_publisher(JointTrajectory, "/eha/reference", EHA_QOS))
    deadline = time.monotonic() + 10
    while any(p.get_subscription_count() == 0 for p in pubs) or node.count_publishers("/eha/valve_current") == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
        assert time.monotonic() < deadline, "controller did not connect"
    time.sleep(0.5)

    def drive(k: int) -> float:
        n = len(sub_u)
        s = JointState(name=["piston"], position=[1e-4], velocity=[0.01], effort=[50.0])
        s.header.stamp.sec = k
        d = WrenchStamped()
        d.header.stamp.sec = k
        d.wrench.force.x = 40.0
        r = JointTrajectory(joint_names=["piston"])
        r.header.stamp.sec = k
        r.points = [JointTrajectoryPoint(positions=[0.0], velocities=[0.02], accelerations=[0.1]),
                    JointTrajectoryPoint(positions=[0.0], velocities=[0.02], accelerations=[0.2],
                                         time_from_start=Duration(nanosec=1_000_000))]  # one period later
        for p, m in zip(pubs, (s, d, r)):
            p.publish(m)
        t_end = time.monotonic() + 5
        while len(sub_u) == n:
            rclpy.spin_once(node, timeout_sec=0.05)
            assert time.monotonic() < t_end, "no valve current"
        return sub_u[-1]

    u1 = drive(1)
    # the plant's lockstep retry (same state again): no second current, which the plant would take
    # as the answer to its next sample; the next sample is answered once (one writer: in order)
    n = len(sub_u)
    retry = JointState(name=["piston"], position=[1e-4], velocity=[0.01], effort=[50.0])
    retry.header.stamp.sec = 1
    pubs[0].publish(retry)
    r = _call(node, sset, SetParameters.Request(parameters=[_dbl("K3", 40.0)])).results[0]
    assert r.successful, r.reason
    u2 = drive(2)
    t_end = time.monotonic() + 0.3  # a late extra current would come after u2: look for one
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    assert sub_u[n:] == [u2]
    p = {**load_params()["controller_node"], "K1v": 90.0}
    model, gains, _ = controller_gains(p, 1e-3)  # the damping designed for these gains, as the node does
    ref = jerk_from_points(0.0, 0.02, 0.1, 0.2, 1e-3)
    ctl = TrackingController(model, gains, 1e-3)
    e1 = ctl.step(ref, 1e-4, 0.01, 50.0 / model.A, 40.0)
    ctl.set_gains(controller_gains({**p, "K3": 40.0}, 1e-3)[1])  # a live change is designed for again
    e2 = ctl.step(ref, 1e-4, 0.01, 50.0 / model.A, 40.0)
    assert u1 == pytest.approx(e1, rel=1e-12)
    assert u2 == pytest.approx(e2, rel=1e-12)
    assert u1 != u2
    assert proc.poll() is None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown(controller, sig):
    proc, node, summary, name = controller
    # Fully up (constructed and spinning) once its parameter service answers.
    get = node.create_client(GetParameters, f"/{name}/get_parameters")
    _call(node, get, GetParameters.Request(names=["K3"]))
    proc.send_signal(sig)
    assert proc.wait(timeout=10) == 0
    data = json.loads(summary.read_text())
    assert data["node"] == "controller_node" and "/eha/valve_current" in data["published"]


def test_bad_params_file_fails_with_reason(tmp_path):
    p = load_params()
    pfile = tmp_path / "bad.yaml"
    write_params({"controller_node": {**p["controller_node"], "K3": -5.0}}, pfile)
    r = subprocess.run([str(BIN / "controller_node"), "--ros-args", "--params-file", str(pfile)], env=ENV,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode != 0
    assert "K3" in r.stdout + r.stderr


def test_event_log_and_log_at_take_every_level_from_one_call_site(capfd):
    """rclpy raises when one call site logs at a second severity; the loops' EventLog and the bridge's
    log callback pass every level through one function, so each level needs a site of its own (a
    controller died at its first "control resumed" after a warning). Every line comes out, in order,
    at the severity asked for (rcutils writes them to stderr)."""
    from eha_control.nodes.logs import EventLog, log_at

    levels = ("warning", "info", "error", "info", "warn")
    severity = {"warning": "WARN", "warn": "WARN", "info": "INFO", "error": "ERROR"}
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("event_log_test", context=ctx)
        event = EventLog(node, min_interval=0.0)
        for level in levels:
            event(level, f"event at {level}")
            log_at(node.get_logger(), level, f"line at {level}")
        assert event.suppressed == 0  # min_interval 0: nothing held back
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    got = [(ln.split("]")[0].lstrip("["), ln.rpartition(": ")[2]) for ln in capfd.readouterr().err.splitlines()
           if "[event_log_test]" in ln]
    want = [(severity[lv], f"{kind} at {lv}") for lv in levels for kind in ("event", "line")]
    assert got == want
