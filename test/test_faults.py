"""Faults injected into real node processes over real DDS (loopback, this run's own domain).

Each test injects one fault and asserts the outcome: watchdog to 0 mA, stale inputs, NaN/inf
rejection, stroke-limit safe stop, a killed or signalled recorder, a node that fails to start.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
import rclpy.duration
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from eha_control.bag.mcap_io import read_bag_info, read_messages
from eha_control.config import load_params, write_params
from eha_control.control.paper_cases import case_params
from eha_control.nodes.executor import make_executor
from eha_control.nodes.logs import EVENT_LOG_INTERVAL_S
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS, LATCHED_QOS
from eha_control.tools.graph import start_graph, stop
from eha_control.tools.remote import call
from eha_control.topics import TOPIC_RECORDER_READY

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
P = load_params()
WATCHDOG_S = float(P["plant_node"]["watchdog_timeout"])  # plant: no command for this long -> 0 mA
STATE_TIMEOUT_S = float(P["controller_node"]["state_timeout"])  # controller: stale inputs -> 0 mA
PERIOD_S = 1.0 / float(P["plant_node"]["rate_hz"])
REQUIRED_REACTION_MS = 10.0  # 0 mA within 10 ms of the commands stopping (met by the timeouts; measured by bench)
DIAG_REL = 1e-5  # diagnostics carry values to 6 significant digits
# How long the probe waits to see an outcome (0 mA on the bus, a diagnostic) on a loaded machine; the
# timing of the reaction is asserted from the nodes' own measurement, not from this wait [s]
OUTCOME_WAIT_S = 30.0
# The graph's start and this probe's discovery of it: a hang guard, not a timing bound. The separate realtime
# graph takes most of two cores, and beside the suite's other worker the probe (normal scheduling) waited more
# than 30 s for its first current once, while the loop ran [s]
START_GUARD_S = 120.0
STALL_S = 1.0  # a stop of the plant process [s]
LOCKED_DRIFT_M = 1e-4  # what the piston may move at 0 mA, locked by the oil, over a stall [m]
SAMPLE_AGE_LIMIT_S = float(P["controller_node"]["sample_age_limit"])  # controller: older samples -> 0 mA
OLD_SAMPLE_S = 4 * SAMPLE_AGE_LIMIT_S  # a state's age at its delivery [s]


class Probe:
    """A test-side node: records valve/applied currents and the latest diagnostics per status name."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("fault_probe")
        # (publication time [s, monotonic], mA): a sample this reader missed comes again after a
        # heartbeat (0.1 s, config/fastdds.xml), later than newer ones: judged by when it was sent
        self.applied: list[tuple[float, float]] = []
        self.valve: list[tuple[float, float]] = []
        offset_ns = time.time_ns() - time.monotonic_ns()  # DDS timestamps are system clock

        def sent(info: dict) -> float:
            return (info["source_timestamp"] - offset_ns) * 1e-9
        self.diag: dict[str, dict[str, str]] = {}
        self.diag_n: dict[str, int] = {}  # diagnostics received per status name
        self.level: dict[str, int] = {}
        self.message: dict[str, str] = {}
        n = self.node
        self.inputs = PolledInputs(n)  # polled: take() gives DDS's message info (source timestamp)
        self.inputs.add(Float64, "/eha/applied_current", EHA_QOS,
                        lambda m, info: self.applied.append((sent(info), m.data)))
        self.inputs.add(Float64, "/eha/valve_current", EHA_QOS, lambda m, info: self.valve.append((sent(info), m.data)))
        self.states: list[tuple[float, float, float]] = []  # (publication time [s, monotonic], x1 [m], x2 [m/s])
        self.inputs.add(JointState, "/eha/state", EHA_QOS,
                        lambda m, info: self.states.append((sent(info), m.position[0], m.velocity[0])))
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.executor = make_executor()  # the C++ events executor keeps up with 2 kHz of callbacks
        self.executor.add_node(n)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}
            self.diag_n[st.name] = self.diag_n.get(st.name, 0) + 1
            self.level[st.name] = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            self.message[st.name] = st.message

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)
        self.inputs.take_all()

    def spin_until(self, cond, timeout: float, what: str) -> None:
        t_end = time.monotonic() + timeout
        while not cond():
            self.spin_once(0.01)
            # the condition is asked again before giving up: a starved probe's spin may outlast the timeout
            assert cond() or time.monotonic() < t_end, f"timed out waiting for {what}"

    def close(self) -> None:
        self.inputs.destroy()
        self.node.destroy_node()
        rclpy.shutdown()


@pytest.fixture()
def probe():
    pr = Probe()
    yield pr
    pr.close()


def realtime_params(tmp: Path, **plant: object) -> Path:
    params = case_params("4", load_params())
    for n in ("plant_node", "dob_node", "controller_node", "reference_node", "recorder_node"):
        params[n]["lockstep"] = False
    params["plant_node"].update({"duration": 0.0, "min_state_subscribers": 2, **plant})  # dob, controller
    pfile = tmp / "params.yaml"
    write_params(params, pfile)
    return pfile


GRAPH = ("dob_node", "controller_node", "reference_node", "plant_node")


@pytest.fixture()
def graph(tmp_path):
    pfile = realtime_params(tmp_path)
    # info level: the fault tests check the "resumed" lines too (an info line after a warning from one
    # call site is what rclpy refuses)
    procs = start_graph(pfile, tmp_path, tmp_path / "none.mcap", False, nodes=GRAPH, log_level="info")
    yield procs, pfile, tmp_path
    stop(procs, tuple(procs))


def _running(probe: Probe, settle: float = 1.5) -> None:
    """Control is closed and past its start-up transient: non-zero currents for `settle` seconds."""
    probe.spin_until(lambda: any(u != 0.0 for _, u in probe.applied), START_GUARD_S, "closed loop")
    t_end = time.monotonic() + settle
    probe.spin_until(lambda: time.monotonic() > t_end, settle + 5.0, "settling")


@pytest.mark.parametrize("victim", ["controller_node", "dob_node"])
def test_killed_node_valve_to_zero_then_resume(graph, probe, victim):
    """The reaction time is the one the node measures where the current is decided; the probe checks
    the outcome on the bus (0 mA, held, then resumed) by publication times, not its timing: a sample
    the probe's reader drops is repaired by DDS reliability at the next heartbeat, after newer ones."""
    procs, pfile, run_dir = graph
    _running(probe)
    procs[victim].kill()
    t_kill = time.monotonic()
    procs[victim].wait()
    probe.spin_until(lambda: probe.applied and probe.applied[-1][1] == 0.0 and probe.applied[-1][0] > t_kill,
                     OUTCOME_WAIT_S, "0 mA applied")
    t_zero = next(t for t, u in probe.applied if t > t_kill and u == 0.0)
    bound = (WATCHDOG_S if victim == "controller_node" else STATE_TIMEOUT_S) + PERIOD_S
    assert 1e3 * bound < REQUIRED_REACTION_MS, "the configured timeouts cannot meet the 10 ms requirement"
    # ... and the applied current stays at 0 while the node is gone; longer than the event log's interval,
    # so that the "resumed" line after the fault's warning is logged, not suppressed
    t_hold = time.monotonic() + EVENT_LOG_INTERVAL_S + 0.2
    probe.spin_until(lambda: time.monotonic() > t_hold, 2.0, "hold")
    late = [(round(1e3 * (t - t_zero), 1), u) for t, u in probe.applied if t > t_zero + 0.005 and u != 0.0]
    assert not late, late[:10]
    if victim == "controller_node":  # the plant's watchdog tripped, measured by the plant itself
        probe.spin_until(lambda: probe.diag.get("eha/plant", {}).get("watchdog") == "tripped", OUTCOME_WAIT_S,
                            "plant diag")
        assert probe.level["eha/plant"] == 1
        _assert_reacted_at_first_step(probe.diag["eha/plant"], "watchdog_reaction", WATCHDOG_S)
    else:  # the controller saw d_hat go stale and commanded 0 mA itself (d_hat's age is judged by the
        # state's stamps, so the bound on its reaction also holds the state's age: only the lower one here)
        probe.spin_until(lambda: probe.message.get("eha/controller") == "d_hat stale", OUTCOME_WAIT_S,
                            "controller diag")
        assert float(probe.diag["eha/controller"]["stale_reaction_ms"]) > 1e3 * STATE_TIMEOUT_S * (1 - DIAG_REL), \
            f"controller {probe.diag['eha/controller']}; dob (last) {probe.diag.get('eha/dob')}"
    # the node comes back: control resumes
    procs[victim] = start_graph(pfile, run_dir, run_dir / "none.mcap", False, nodes=(victim,), log_level="info")[victim]
    n0 = len(probe.applied)
    try:
        probe.spin_until(lambda: sum(1 for _, u in probe.applied[n0:] if u != 0.0) > 200, 30.0, "resumed control")
    except AssertionError as exc:  # say what the graph was doing
        log = (run_dir / f"{victim}.log").read_text()[-2000:]
        raise AssertionError(f"{exc}; restarted {victim} alive: {procs[victim].poll() is None}; "
                             f"controller: {probe.message.get('eha/controller')} {probe.diag.get('eha/controller')}; "
                             f"dob: {probe.diag.get('eha/dob')}; {victim} log: {log}") from None
    # the node that logged the fault at warning level logs its end at info level, and lives on (rclpy
    # refused that from one call site); a loaded machine may flap the controller's inputs, so its line is
    # not awaited: its survival is what the resumed control above already needed
    if victim == "controller_node":
        probe.spin_until(lambda: probe.diag.get("eha/plant", {}).get("watchdog") == "ok", OUTCOME_WAIT_S, "watchdog ok")
        assert "valve commands resumed" in (run_dir / "plant_node.log").read_text()
    watcher = "plant_node" if victim == "controller_node" else "controller_node"
    assert procs[watcher].poll() is None


def test_commands_queued_in_a_stalled_plant_do_not_rearm_its_watchdog(graph, probe):
    """The plant process stalls (SIGSTOP) while the controller still sends, and the controller dies: when
    the plant runs again, the commands queued for it are older than the watchdog allows. They are counted
    stale, not applied: the valve goes to 0 mA and stays there (a command counts from when it was sent)."""
    procs, _pfile, _run_dir = graph
    _running(probe)
    plant = procs["plant_node"]
    # stale commands before the stall (a loaded machine delivers some later than the watchdog allows)
    stale0 = float(probe.diag.get("eha/plant", {}).get("valve_stale", "0"))
    plant.send_signal(signal.SIGSTOP)
    try:
        time.sleep(0.5 * STATE_TIMEOUT_S)  # the controller's state is still fresh: non-zero commands queue up
        procs["controller_node"].kill()
        t_kill = time.monotonic()
        procs["controller_node"].wait()
        time.sleep(10 * WATCHDOG_S)
    finally:
        plant.send_signal(signal.SIGCONT)
    probe.spin_until(lambda: probe.applied and probe.applied[-1][1] == 0.0 and probe.applied[-1][0] > t_kill,
                     OUTCOME_WAIT_S, "0 mA applied")
    t_hold = time.monotonic() + 0.3
    probe.spin_until(lambda: time.monotonic() > t_hold, 2.0, "hold")
    # after the first 0 mA (a current the plant computed before SIGSTOP may be published after SIGCONT)
    t_zero = next(t for t, u in probe.applied if t > t_kill and u == 0.0)
    after = [(round(1e3 * (t - t_zero), 1), u) for t, u in probe.applied if t > t_zero and u != 0.0]
    assert not after, after[:10]
    # the controller is gone: the watchdog stays tripped, and the queued commands were counted stale
    probe.spin_until(lambda: probe.diag.get("eha/plant", {}).get("watchdog") == "tripped"
                     and float(probe.diag["eha/plant"].get("valve_stale", "0")) > stale0, OUTCOME_WAIT_S, "plant diag")


def test_a_stalled_plant_process_holds_the_current_no_longer_than_its_watchdog(graph, probe):
    """The simulated plant's physics goes on while its process is stopped (SIGSTOP, 1 s): the current the
    driver holds ends at its watchdog, as a driver's own watchdog would end it, so the piston moves at most
    what that current moves it in watchdog_timeout. Bound: the fastest velocity before the stall over the
    watchdog and two periods, plus 0.1 mm for what the locked piston does at 0 mA (oil compression under the
    load; the held current for the whole second moved it tens of millimetres)."""
    procs, _pfile, _run_dir = graph
    _running(probe)
    plant = procs["plant_node"]
    plant.send_signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        time.sleep(STALL_S)
    finally:
        plant.send_signal(signal.SIGCONT)
    t_cont = time.monotonic()
    n_diag = probe.diag_n.get("eha/plant", 0)
    probe.spin_until(lambda: probe.states and probe.states[-1][0] > t_cont + 0.1
                     and probe.diag_n.get("eha/plant", 0) > n_diag, OUTCOME_WAIT_S, "states and diagnostics again")
    before = [st for st in probe.states if st[0] < t_stop]
    after = next(st for st in probe.states if st[0] > t_cont)
    v_max = max(abs(v) for _, _, v in before[-1000:])
    moved = abs(after[1] - before[-1][1])
    assert moved <= v_max * (WATCHDOG_S + 2 * PERIOD_S) + LOCKED_DRIFT_M, (moved, v_max, probe.diag.get("eha/plant"))
    assert probe.level["eha/plant"] != 2, probe.message["eha/plant"]  # no stroke-limit stop


def _assert_reacted_at_first_step(diag: dict[str, str], key: str, timeout: float) -> None:
    """The node reacted after `timeout` [s], at the first loop step past it: by at most the period that
    ended at the reacting step (the step before saw its input fresh). How long that period is, is the
    machine's (a loaded 2-core VM stalled a loop 11 ms); `./eha.sh bench` measures the reaction times."""
    reaction, step = float(diag[f"{key}_ms"]), float(diag[f"{key}_step_ms"])
    assert 1e3 * timeout * (1 - DIAG_REL) < reaction <= (1e3 * timeout + step) * (1 + DIAG_REL), diag


def test_stale_state_commands_zero(graph, probe):
    """The state stops (plant killed): the controller itself commands 0 mA after state_timeout."""
    procs, pfile, run_dir = graph
    _running(probe)
    procs["plant_node"].kill()
    t_stop = time.monotonic()
    procs["plant_node"].wait()
    probe.spin_until(lambda: probe.valve and probe.valve[-1][1] == 0.0 and probe.valve[-1][0] > t_stop,
                     OUTCOME_WAIT_S, "0 mA commanded")
    probe.spin_until(lambda: probe.message.get("eha/controller") == "state stale", OUTCOME_WAIT_S, "controller diag")
    assert probe.level["eha/controller"] == 1
    _assert_reacted_at_first_step(probe.diag["eha/controller"], "stale_reaction", STATE_TIMEOUT_S)
    # a plant comes back (from rest): control resumes
    procs["plant_node"] = start_graph(pfile, run_dir, run_dir / "none.mcap", False, nodes=("plant_node",))[
        "plant_node"]
    n0 = len(probe.valve)
    probe.spin_until(lambda: sum(1 for _, u in probe.valve[n0:] if u != 0.0) > 200, 30.0, "resumed control")


def _node(exe: str, pfile: Path, summary: Path) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / exe), "--ros-args", "--params-file", str(pfile),
                             "-p", f"summary_path:={summary}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _stop_and_summary(proc: subprocess.Popen, summary: Path) -> dict:
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=15) == 0, proc.stdout.read() if proc.stdout else ""
    return json.loads(summary.read_text())


def _state(x1: float, stamp_ns: int) -> JointState:
    m = JointState(name=["piston"], position=[x1], velocity=[0.0], effort=[0.0])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return m


def test_a_state_sampled_longer_ago_than_the_timeout_commands_zero(tmp_path, probe):
    """A state delivered at once but sampled longer ago than sample_age_limit (what a chain that stays behind
    hands on) is not commanded from: the controller commands 0 mA and says so, however promptly it received
    it; states sampled now are answered with a current again. (Judged by receipt alone, such states were
    commanded from: 15 mm of error in a CAN run whose chain fell 400 ms behind.)"""
    pfile = realtime_params(tmp_path)
    summary = tmp_path / "ctl.json"
    ctl = _node("controller_node", pfile, summary)
    n = probe.node
    pub_s = n.create_publisher(JointState, "/eha/state", EHA_QOS)
    pub_d = n.create_publisher(WrenchStamped, "/eha/disturbance_estimate", EHA_QOS)
    pub_r = n.create_publisher(JointTrajectory, "/eha/reference", EHA_QOS)

    def send(age_s: float) -> None:
        """A state at x1 = 0, its d_hat 0 and a reference at 1 mm, all stamped age_s ago."""
        t = time.time_ns() - int(age_s * 1e9)
        pub_s.publish(_state(0.0, t))
        d = WrenchStamped()
        d.header.stamp = _state(0.0, t).header.stamp
        pub_d.publish(d)
        r = JointTrajectory(joint_names=["piston"])
        r.header.stamp = d.header.stamp
        r.points = [JointTrajectoryPoint(positions=[1e-3], velocities=[0.0], accelerations=[0.0]),
                    JointTrajectoryPoint(positions=[1e-3], velocities=[0.0], accelerations=[0.0],
                                         time_from_start=Duration(nanosec=int(PERIOD_S * 1e9)))]
        pub_r.publish(r)

    def feed_until(age_s: float, cond, what: str) -> None:
        t_end = time.monotonic() + OUTCOME_WAIT_S
        while not cond():
            send(age_s)
            probe.spin_once(PERIOD_S)
            assert time.monotonic() < t_end, f"timed out waiting for {what}: {probe.diag.get('eha/controller')}"

    try:
        n0 = len(probe.valve)
        feed_until(0.0, lambda: any(u != 0.0 for _, u in probe.valve[n0:]), "a current for fresh states")
        t_old = time.monotonic()
        feed_until(OLD_SAMPLE_S, lambda: time.monotonic() > t_old + 0.5
                   and probe.message.get("eha/controller") == "state sampled too long ago", "its diagnostic")
        # sent from 20 ms after the switch on: a fresh state's command still on its way is sent before, and
        # one the controller got to later is stale by then
        after = [u for t, u in probe.valve if t > t_old + 0.02]
        assert after and all(u == 0.0 for u in after), sorted({u for u in after if u != 0.0})[:5]
        n1 = len(probe.valve)
        feed_until(0.0, lambda: any(u != 0.0 for _, u in probe.valve[n1:]), "control resumed")
    finally:
        _stop_and_summary(ctl, summary)


def test_nan_inputs_rejected_never_reach_valve(tmp_path, probe):
    """NaN/inf in state, d_hat, reference (controller) and valve current (plant): counted, dropped."""
    pfile = realtime_params(tmp_path, min_state_subscribers=1)
    sc, sp = tmp_path / "ctl.json", tmp_path / "plant.json"
    ctl, plant = _node("controller_node", pfile, sc), _node("plant_node", pfile, sp)
    n = probe.node
    pub_s = n.create_publisher(JointState, "/eha/state", EHA_QOS)
    pub_d = n.create_publisher(WrenchStamped, "/eha/disturbance_estimate", EHA_QOS)
    pub_r = n.create_publisher(JointTrajectory, "/eha/reference", EHA_QOS)
    pub_u = n.create_publisher(Float64, "/eha/valve_current", EHA_QOS)

    def send(v: float, streams: tuple[int, ...] = (0, 1, 2)) -> None:
        """One sample of value v on each of the controller's input streams named (0 state, 1 d_hat, 2 ref)."""
        t = time.time_ns()
        if 0 in streams:
            pub_s.publish(_state(v, t))
        if 1 in streams:
            d = WrenchStamped()
            d.header.stamp = _state(0.0, t).header.stamp
            d.wrench.force.x = v
            pub_d.publish(d)
        if 2 in streams:
            r = JointTrajectory(joint_names=["piston"])
            r.header.stamp = _state(0.0, t).header.stamp
            r.points = [JointTrajectoryPoint(positions=[v], velocities=[0.0], accelerations=[0.0]),
                        JointTrajectoryPoint(positions=[v], velocities=[0.0], accelerations=[0.0],
                                             time_from_start=Duration(nanosec=int(PERIOD_S * 1e9)))]
            pub_r.publish(r)

    keys = ("rejected_state", "rejected_dhat", "rejected_ref")

    def rejected() -> tuple[int, ...]:
        d = probe.diag.get("eha/controller", {})
        return tuple(int(float(d.get(k, 0.0))) for k in keys)

    try:
        # valve current: the plant and this probe itself subscribe
        probe.spin_until(lambda: pub_s.get_subscription_count() >= 1 and pub_u.get_subscription_count() >= 2
                         and n.count_publishers("/eha/valve_current") >= 2, 20.0, "nodes up")
        # Our writer matching a node's reader is not the reverse: samples sent before the reader has
        # matched our writer are dropped (plant: valve_rejected 0 in 1 of 5 fresh-clone suites;
        # controller: 8 of 9 states rejected on a loaded machine). Warm-up until each reader has
        # counted one: the plant a finite 0 mA, the controller one rejected sample per stream.
        t_warm = time.monotonic()
        while float(probe.diag.get("eha/plant", {}).get("valve_rx", 0.0)) < 1.0 or min(rejected()) < 1:
            pub_u.publish(Float64(data=0.0))
            send(math.nan, tuple(i for i, c in enumerate(rejected()) if c < 1))
            probe.spin_once(0.05)
            assert time.monotonic() - t_warm < OUTCOME_WAIT_S, f"warm-up: plant {probe.diag.get('eha/plant')}, " \
                f"controller rejected {rejected()}"
        # the warm-up's counts, once two diagnostics in a row agree (nothing of it still in flight)
        seen, base = probe.diag_n.get("eha/controller", 0), rejected()
        probe.spin_until(lambda: probe.diag_n.get("eha/controller", 0) >= seen + 2, OUTCOME_WAIT_S, "diagnostics")
        while rejected() != base:
            seen, base = probe.diag_n["eha/controller"], rejected()
            probe.spin_until(lambda s=seen: probe.diag_n["eha/controller"] > s, OUTCOME_WAIT_S, "diagnostics")
        bad = [math.nan, math.inf, -math.inf]
        # the plant is stalled while the bad currents are sent: they reach it older than its watchdog
        # allows, and are still counted rejected (not stale), at any machine speed
        plant.send_signal(signal.SIGSTOP)
        try:
            for i, v in enumerate(bad * 3):
                send(v)
                pub_u.publish(Float64(data=v))
                probe.spin_once(0.002 * (i + 1))
            time.sleep(10 * WATCHDOG_S)
        finally:
            plant.send_signal(signal.SIGCONT)
        want = tuple(b + 9 for b in base)
        probe.spin_until(lambda: rejected() == want, OUTCOME_WAIT_S, f"controller rejected {want}")
        probe.spin_until(lambda: float(probe.diag.get("eha/plant", {}).get("valve_rejected", 0.0)) >= 9.0,
                         OUTCOME_WAIT_S, "plant rejected 9")
    finally:
        cs, ps = _stop_and_summary(ctl, sc), _stop_and_summary(plant, sp)
    assert tuple(int(cs["counts"][k]) for k in keys) == want  # each of the 9, nothing else
    assert ps["counts"]["valve_rejected"] == 9  # ours (the controller sends only finite currents)
    # the only non-finite valve currents on the bus are the 9 this test sent; none was ever applied
    assert sum(1 for _, u in probe.valve if not math.isfinite(u)) == 9
    assert all(math.isfinite(u) for _, u in probe.applied)


def test_nan_parameter_rejected(tmp_path, probe):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    pfile = realtime_params(tmp_path, min_state_subscribers=1)
    sp = tmp_path / "plant.json"
    plant = _node("plant_node", pfile, sp)
    try:
        cli = probe.node.create_client(SetParameters, "/plant_node/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        for name, v in (("current_limit", math.nan), ("watchdog_timeout", math.inf), ("m", -math.inf)):
            req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=v))])
            # as `./eha.sh param` calls: sent again until answered (a response right after discovery can be
            # lost: the first request once went unanswered for 10 s in a fresh-clone suite)
            res = call(probe.node, cli, req, wait=20.0).results[0]
            assert not res.successful and res.reason, name
    finally:
        _stop_and_summary(plant, sp)


def test_stroke_limit_safe_stop(tmp_path, probe):
    """A controller gone mad (constant +5 mA): the piston reaches the stroke limit, the plant stops it."""
    limit = float(P["plant_node"]["stroke_limit"])
    pfile = realtime_params(tmp_path, min_state_subscribers=1, disturbance_enabled=False)
    sp = tmp_path / "plant.json"
    plant = _node("plant_node", pfile, sp)
    n = probe.node
    x1: list[float] = []
    n.create_subscription(JointState, "/eha/state", lambda m: x1.append(m.position[0]), EHA_QOS)
    pub_u = n.create_publisher(Float64, "/eha/valve_current", EHA_QOS)
    others = (n.create_publisher(WrenchStamped, "/eha/disturbance_estimate", EHA_QOS),
              n.create_publisher(JointTrajectory, "/eha/reference", EHA_QOS))
    try:
        probe.spin_until(lambda: len(x1) > 0, 20.0, "plant started")
        t_end = time.monotonic() + 10.0
        while probe.level.get("eha/plant", 0) < 2:
            pub_u.publish(Float64(data=5.0))
            probe.spin_once(0.002)
            assert time.monotonic() < t_end, "no safe stop"
        assert "stroke limit" in probe.message["eha/plant"]
        t_hold = time.monotonic() + 0.3
        while time.monotonic() < t_hold:  # commands keep coming: the stop is latched
            pub_u.publish(Float64(data=5.0))
            probe.spin_once(0.002)
        assert probe.applied[-1][1] == 0.0
        assert max(x1) > limit
    finally:
        summary = _stop_and_summary(plant, sp)
    assert "stroke limit" in summary["fault"]
    del others


def _recorder(tmp: Path) -> tuple[subprocess.Popen, Path, Path]:
    bag, summary = tmp / "rec.mcap", tmp / "rec.json"
    pfile = tmp / "rec.yaml"
    write_params({"recorder_node": {**load_params()["recorder_node"], "lockstep": False}}, pfile)
    proc = subprocess.Popen([str(BIN / "recorder_node"), "--ros-args", "--params-file", str(pfile),
                             "-p", f"output:={bag}", "-p", f"summary_path:={summary}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, bag, summary


@pytest.fixture
def recorder(tmp_path: Path) -> Iterator[tuple[subprocess.Popen, Path, Path]]:
    """A realtime recorder_node (its process, bag, summary); killed at teardown if the test left it running
    (a failing test), so no recorder outlives its test."""
    proc, bag, summary = _recorder(tmp_path)
    try:
        yield proc, bag, summary
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def _feed(probe: Probe, duration: float) -> tuple[int, Any]:
    """Publish states for `duration` once the recorder says it is ready (every topic it records matched);
    (states sent, their publisher)."""
    node = probe.node
    pub = node.create_publisher(JointState, "/eha/state", EHA_QOS)
    others = [node.create_publisher(cls, topic, EHA_QOS) for cls, topic in (
        (JointTrajectory, "/eha/reference"), (WrenchStamped, "/eha/disturbance_estimate"),
        (Float64, "/eha/valve_current"), (Float64, "/eha/applied_current"))]
    ready: list[bool] = []
    node.create_subscription(Bool, TOPIC_RECORDER_READY, lambda m: ready.append(m.data), LATCHED_QOS)
    probe.spin_until(lambda: bool(ready), 20.0, "recorder ready")
    del others  # the node keeps them; they only had to exist
    n, t_end = 0, time.monotonic() + duration
    while time.monotonic() < t_end:
        pub.publish(_state(1e-3, time.time_ns()))
        n += 1
        time.sleep(0.002)
    return n, pub


def _killed_recorder(recorder: tuple[subprocess.Popen, Path, Path], probe: Probe) -> tuple[float, int]:
    """A recorder SIGKILLed after 3 s of states: its bag is truncated yet readable up to its last chunk;
    (seconds between the last state in the bag and the kill, states sent)."""
    proc, bag, _ = recorder
    sent, _ = _feed(probe, 3.0)
    t_kill_ns = time.time_ns()
    proc.kill()
    proc.wait()
    info = read_bag_info(bag)
    assert info["truncated"]
    got = [log for _t, _ty, log, _m in read_messages(bag, topics=["/eha/state"])]
    assert 0 < len(got) < sent
    return (t_kill_ns - max(got)) * 1e-9, sent


def test_recorder_sigkill_leaves_bag_readable_to_last_chunk(recorder, probe):
    _killed_recorder(recorder, probe)


@pytest.mark.timing
def test_recorder_sigkill_loses_at_most_a_flush_period(recorder, probe):
    """Chunks are flushed at least every flush_period: at most that much (plus a scheduling margin of a
    recorder that keeps up with 500 states/s) is lost."""
    lost_s, _sent = _killed_recorder(recorder, probe)
    assert lost_s <= float(P["recorder_node"]["flush_period"]) + 0.3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_recorder_signal_closes_bag_with_everything(recorder, probe, sig):
    proc, bag, summary = recorder
    sent, pub = _feed(probe, 1.0)
    # every state delivered before the signal: the recorder drains until drain_quiet (0.2 s) passes without a
    # message, and on a loaded machine this publisher's DDS threads once held 16 of 364 states back longer than
    # that (a fresh clone's suite); what is checked is the signal's handling, not the machine
    assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10)), "the recorder did not acknowledge every state"
    proc.send_signal(sig)
    assert proc.wait(timeout=15) == 0
    info = read_bag_info(bag)
    assert not info["truncated"]
    assert info["topics"]["/eha/state"]["count"] == sent
    assert json.loads(summary.read_text())["received"]["/eha/state"] == sent


def test_node_dying_stops_the_graph(tmp_path):
    """A node of `eha.sh run` that dies mid-run: the run stops every other node and exits non-zero, naming it."""
    bag = tmp_path / "run.mcap"
    run = subprocess.Popen([sys.executable, "-m", "eha_control.tools.cli", "run", "--duration", "600",
                            "--record", str(bag)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 120.0
        # the plant's summary path names the run directory; the controller's states arrive once it answers
        while not list((tmp_path / "run.d").glob("*.log")) or not _pids(f"controller_node.*{tmp_path}"):
            assert run.poll() is None and time.monotonic() < deadline, run.communicate()
            time.sleep(0.1)
        time.sleep(1.0)
        for pid in _pids(f"controller_node.*{tmp_path}"):
            os.kill(pid, signal.SIGKILL)
        _out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 1 and "controller_node exited with code -9" in err, err
    assert _pids(str(tmp_path)) == [], "nodes left running"


def _pids(pattern: str) -> list[int]:
    r = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True)
    return [int(p) for p in r.stdout.split() if int(p) != os.getpid()]
