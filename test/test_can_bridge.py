"""CAN bridge: valve guard and velocity estimator (pure), the bridge core against the rig emulator on
an in-process `virtual` bus (closed loop, watchdog, bad frames, bus-off recovery), and the node graph
against the emulator in separate processes on udp_multicast inside a private network namespace."""
from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from eha_control.canbus.bridge import (
    CAN_ERR_BUSOFF,
    BridgeConfig,
    CanBridge,
    StateSample,
    VelocityEstimator,
    phase_error,
)
from eha_control.canbus.codec import DEFAULT_NAMES, DriverStatus, RigCodec
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_control.config import load_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.observer import make_estimator
from eha_control.control.paper_cases import case_params
from eha_control.control.reference import Reference
from eha_control.param_specs import CAN_BRIDGE, CAN_NAME_KEYS, CAN_NAME_PREFIX, EXTRA_DEFAULTS
from eha_control.tools import netns as netns_tools
from eha_sim.rig_emulator import RigEmulator
from eha_sim.simulate import metrics, simulate

DT = 1e-3
CODEC = RigCodec()
LIMITS = GuardLimits(watchdog_timeout=0.01, current_limit=10.0, stroke_limit=0.05)
G = GuardStatus


# ----- ValveGuard (pure) ------------------------------------------------------------------------
def test_guard_passes_clamps_and_rejects_non_finite() -> None:
    g = ValveGuard(LIMITS)
    assert g.applied(0.0, 0.0) == (0.0, G.NO_COMMAND)
    assert g.command(2.5, 0.0)
    assert g.applied(0.001, 0.0) == (2.5, G.OK)
    g.command(-30.0, 0.002)
    assert g.applied(0.002, 0.0) == (-10.0, G.CURRENT_LIMIT)
    for bad in (math.nan, math.inf, -math.inf):
        assert not g.command(bad, 0.003)
    assert g.applied(0.003, 0.0) == (-10.0, G.CURRENT_LIMIT)  # the last finite command still holds
    assert g.counts["rejected"] == 3 and g.counts["accepted"] == 2 and g.counts["limited"] == 2


def test_guard_watchdog_trips_once_and_recovers() -> None:
    g = ValveGuard(LIMITS)
    g.command(3.0, 0.0)
    assert g.applied(0.010, 0.0) == (3.0, G.OK)  # exactly the timeout: still fresh
    for t in (0.0101, 0.02, 0.5):
        assert g.applied(t, 0.0) == (0.0, G.WATCHDOG)
    assert g.watchdog_active and g.counts["watchdog_trips"] == 1
    g.command(math.nan, 0.6)  # a NaN does not feed the watchdog
    assert g.applied(0.6, 0.0) == (0.0, G.WATCHDOG)
    g.command(1.0, 0.7)
    assert g.applied(0.7, 0.0) == (1.0, G.OK) and not g.watchdog_active
    g.configure(GuardLimits(watchdog_timeout=1.0, current_limit=0.5))
    assert g.applied(1.5, 0.0) == (0.5, G.CURRENT_LIMIT)


def test_guard_stroke_limit_latches_and_clears_retract_only() -> None:
    g = ValveGuard(LIMITS)
    g.command(4.0, 0.0)
    assert g.applied(0.0, 0.0499)[0] == 4.0
    assert g.applied(0.0, 0.0501) == (0.0, G.FAULT)
    assert "stroke limit" in g.fault and g.counts["faults"] == 1
    assert g.applied(0.0, 0.0) == (0.0, G.FAULT)  # latched: back inside is not enough
    g.command(4.0, 0.001)
    g.applied(0.001, 0.06)
    g.clear_fault()
    assert not g.fault
    assert g.applied(0.001, 0.06) == (0.0, G.RETRACT_ONLY)  # still outside: outward blocked
    g.command(-4.0, 0.002)
    assert g.applied(0.002, 0.06) == (-4.0, G.RETRACT_ONLY)  # inward passes
    assert g.applied(0.002, 0.04) == (-4.0, G.OK)  # inside again: normal
    assert g.applied(0.002, -0.06) == (0.0, G.FAULT)  # a new excursion latches again
    assert g.counts["faults"] == 2
    assert g.applied(0.002, math.nan) == (0.0, G.FAULT)
    h = ValveGuard(GuardLimits(0.01, 10.0, 0.05, stroke_hysteresis=0.002))
    h.command(1.0, 0.0)
    h.applied(0.0, 0.051)
    h.clear_fault()
    for x1 in (0.0499, 0.0501, 0.0485):  # ringing about the limit: no re-latch, outward still blocked
        assert h.applied(0.0, x1) == (0.0, G.RETRACT_ONLY)
    assert h.applied(0.0, 0.0479) == (1.0, G.OK) and h.applied(0.0, 0.0501) == (0.0, G.FAULT)


def test_guard_unknown_position_and_limits_validation() -> None:
    g = ValveGuard(LIMITS)
    g.command(1.0, 0.0)
    assert g.applied(0.0, None) == (0.0, G.NO_POSITION)
    assert ValveGuard(GuardLimits(0.01, 10.0, 0.0)).applied(0.0, None) == (0.0, G.NO_COMMAND)  # no stroke check
    for bad in ({"watchdog_timeout": 0.0, "current_limit": 1.0}, {"watchdog_timeout": 0.01, "current_limit": -1.0},
                {"watchdog_timeout": 0.01, "current_limit": math.nan}):
        with pytest.raises(ValueError):
            GuardLimits(**bad)


# ----- VelocityEstimator (pure) -----------------------------------------------------------------
def test_estimator_exact_on_ramp_and_parabola_with_lost_samples() -> None:
    est = VelocityEstimator(100.0, DT)
    a, v0 = 0.3, 0.02
    k = 0
    for i in range(400):
        steps = 3 if i % 50 == 7 else 1  # now and then two samples lost
        k += steps
        t = k * DT
        v = est.update(v0 * t + 0.5 * a * t * t, steps)
    assert v == pytest.approx(v0 + a * t, abs=1e-9)  # type 2: no error on a constant acceleration


def test_estimator_sine_error_and_quantization_noise() -> None:
    """1 Hz, 8 mm reference: error ~ (f/fn)^2 of the 50 mm/s peak; 0.1 um quantization noise small."""
    fn, w, amp = 100.0, 2 * math.pi, 0.008
    est = VelocityEstimator(fn, DT)
    err = []
    for k in range(3000):
        v = est.update(amp * math.sin(w * k * DT))
        if k > 1000:
            err.append(v - amp * w * math.cos(w * k * DT))
    assert max(map(abs, err)) < 2.0 * (1.0 / fn) ** 2 * amp * w  # measured 5.5e-6 m/s
    est, rng, q = VelocityEstimator(fn, DT), random.Random(3), 1e-7
    vs = [est.update(q * round(rng.uniform(-5, 5))) for _ in range(20000)][500:]
    assert math.sqrt(sum(v * v for v in vs) / len(vs)) < 3e-4  # noise of +-5 LSB jitter; << 50 mm/s


def test_phase_error_wraps_to_the_nearest_grid_point() -> None:
    T = 1e-3
    assert phase_error(10.0003, 10.0, T) == pytest.approx(3e-4)
    assert phase_error(10.0007, 10.0, T) == pytest.approx(-3e-4)  # nearer the previous grid point
    assert phase_error(12.0002, 10.0, T) == pytest.approx(2e-4)  # whole periods do not matter
    assert phase_error(9.9999, 10.0, T) == pytest.approx(-1e-4)


def test_param_names_cover_the_codec_map() -> None:
    assert set(CAN_NAME_KEYS) == set(DEFAULT_NAMES)
    p = {**EXTRA_DEFAULTS, **load_params()["can_bridge_node"]}
    assert set(CAN_BRIDGE) <= set(p)
    from eha_control.nodes.can_bridge_node import signal_names

    assert signal_names(p) == DEFAULT_NAMES
    assert signal_names({**p, CAN_NAME_PREFIX + "supply_msg": ""})["supply_msg"] is None
    BridgeConfig.from_dict(p)


# ----- the bridge core against the emulator, in-process on `virtual` -------------------------------
class Rig:
    """Emulator + bridge on one virtual channel, stepped together on a simulated clock."""

    def __init__(self, emu_overrides: dict | None = None, limits: GuardLimits = LIMITS, **cfg) -> None:
        self.ch = f"eha_bridge_{uuid.uuid4().hex}"
        self.t = 0.0
        self.emu_bus = can.Bus(interface="virtual", channel=self.ch)
        self.emu = RigEmulator(self.emu_bus, {"disturbance_enabled": False, **(emu_overrides or {})}, codec=CODEC)
        self.states: list[StateSample] = []
        self.applied: list[tuple[float, GuardStatus]] = []
        self.opened: list[can.BusABC] = []
        self.guard = ValveGuard(limits)
        self.bridge = CanBridge(self.open, CODEC, self.guard, BridgeConfig(**cfg), on_state=self.states.append,
                                on_applied=lambda u, s: self.applied.append((u, s)),
                                clock=lambda: self.t, wall=lambda: 1e9 + self.t)
        assert self.bridge.open()

    def open(self) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=self.ch)
        self.opened.append(bus)
        return bus

    def step(self, u: float | None | Callable[[StateSample], float]) -> StateSample | None:
        """Emulator period, bridge receive, command (a value, or computed from the new sample), transmit."""
        n = len(self.states)
        self.emu.step(DT)
        self.t = self.emu.t
        self.bridge.poll()
        if callable(u):
            u = u(self.states[-1]) if len(self.states) > n else None
        if u is not None:
            self.guard.command(u, self.t)
        self.bridge.tx_step(self.t)
        return self.states[-1] if len(self.states) > n else None

    def close(self) -> None:
        self.bridge.stop()
        for b in (self.emu_bus, *self.opened):
            b.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_closed_loop_case4_over_virtual_can_matches_offline() -> None:
    """Case 4 through DBC quantization, the estimator and the 1 ms frame pipeline: offline RMS, no loss."""
    params = case_params("4", load_params())
    r = Rig({"disturbance_enabled": True})
    try:
        cp, rp = params["controller_node"], params["reference_node"]
        model, gains, _ = controller_gains(cp, DT)
        est = make_estimator(model, params["dob_node"])
        ctl = TrackingController(model, gains, DT)
        ref = Reference.from_dict(rp)
        err = []

        def control(s: StateSample) -> float:
            rk = ref.sample(r.t, DT)
            if r.t >= 1.0:
                err.append(rk[0] - r.emu.plant.x1)
            return ctl.step(rk, s.x1, s.x2, s.x3, est.update(s.x1, s.x2, s.x3, DT))

        for _ in range(3000):
            r.step(control)
        rms_mm = 1e3 * math.sqrt(sum(e * e for e in err) / len(err))
        offline = metrics(simulate(params, 3.0), 1.0, 3.0)["rms_err_mm"]
        assert rms_mm == pytest.approx(offline, rel=0.15)  # measured 5.1e-4 vs 5.0e-4 mm
        r.emu.step(DT)  # the emulator reads the last command (and sends one more sample set)
        b, e = r.bridge.snapshot(), r.emu.stats
        assert b["valve_sent"] == e["valve_cmds"] == 3000 and e["cmd_gaps"] == 0 and e["stale_cmds"] == 0
        assert b["rx_encoder"] == r.emu.sent_by_kind["encoder"] - 1 == 3000
        assert b["states"] == 3000 and b["states_unpaired"] == 0  # one state per period, x3 of the same period
        assert all(b[f"lost_{k}"] == 0 for k in ("encoder", "pressures", "status", "supply"))
        assert b["rx_supply"] == 300
        assert b["crc_errors"] == b["unknown_frames"] == b["bus_off_events"] == 0
    finally:
        r.close()


def test_watchdog_to_zero_when_commands_stop(rig: Rig) -> None:
    for _ in range(50):
        rig.step(2.0)
    assert rig.applied[-1] == (2.0, G.OK)
    for _ in range(30):
        rig.step(None)
    wd = [k for k, (u, s) in enumerate(rig.applied) if s & G.WATCHDOG]
    assert wd and wd[0] in (59, 60)  # 10 ms after the last command (t = k*dt in floating point)
    assert all(u == 0.0 for u, _ in rig.applied[wd[0]:])
    assert rig.guard.counts["watchdog_trips"] == 1
    assert rig.emu.applied_mA == 0.0  # the driver received the 0 mA frames
    assert not rig.emu.status_bits & DriverStatus.WATCHDOG  # frames kept coming: no driver watchdog
    rig.step(1.0)
    assert rig.applied[-1] == (1.0, G.OK)


def test_malformed_unknown_and_error_frames_are_counted_and_ignored(rig: Rig) -> None:
    for _ in range(20):
        rig.step(1.0)
    inj = can.Bus(interface="virtual", channel=rig.ch)
    try:
        good = CODEC.encode_encoder(0.3, 5)
        bad = bytearray(good.data)
        bad[1] ^= 0x40
        inj.send(can.Message(arbitration_id=0x110, is_extended_id=False, data=bad))  # CRC
        inj.send(can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(good.data[:5]), dlc=5))  # DLC
        inj.send(can.Message(arbitration_id=0x7E0, is_extended_id=False, data=bytes(8)))  # unknown ID
        inj.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8))  # error frame, not bus-off
        n = len(rig.states)
        rig.bridge.poll()
        b = rig.bridge.snapshot()
        assert (b["crc_errors"], b["dlc_errors"], b["unknown_frames"], b["error_frames"]) == (1, 1, 1, 1)
        assert len(rig.states) == n and abs(rig.bridge.x1) < 0.01  # the bad 0.3 m never became a state
        assert b["bus_off_events"] == 0 and rig.bridge.bus is not None
        for _ in range(5):
            rig.step(1.0)
        assert rig.bridge.snapshot()["lost_encoder"] == 0 and len(rig.states) == n + 5
    finally:
        inj.shutdown()


def test_bridge_bus_off_is_recovered_by_reopening(rig: Rig) -> None:
    for _ in range(20):
        rig.step(1.0)
    first = rig.bridge.bus
    inj = can.Bus(interface="virtual", channel=rig.ch)
    inj.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8))  # SocketCAN bus-off report
    inj.shutdown()
    rig.step(1.0)
    assert rig.bridge.bus is None and rig.bridge.counts["bus_off_events"] == 1
    down = 0
    while rig.bridge.bus is None:
        rig.step(1.0)
        down += 1
    assert rig.bridge.counts["reopens"] == 1 and rig.bridge.bus is not first
    assert down == pytest.approx(BridgeConfig().reopen_backoff / DT, abs=2)
    n = len(rig.states)
    for _ in range(30):
        rig.step(1.0)
    assert len(rig.states) >= n + 29 and rig.applied[-1] == (1.0, G.OK)
    assert rig.emu.applied_mA == pytest.approx(1.0)
    assert rig.bridge.snapshot()["tx_bus_down"] >= down  # frames not sent while the bus was closed


def test_send_errors_count_as_bus_off(rig: Rig) -> None:
    for _ in range(5):
        rig.step(1.0)
    bus = rig.bridge.bus

    def fail(*_a, **_k):
        raise can.CanOperationError("Transmit buffer full")

    bus.send = fail
    for _ in range(BridgeConfig().send_error_limit):
        rig.step(1.0)
    assert rig.bridge.counts["send_errors"] == 10 and rig.bridge.counts["bus_off_events"] == 1
    for _ in range(150):
        rig.step(1.0)
    assert rig.bridge.bus is not None and rig.bridge.bus is not bus and rig.bridge.counts["reopens"] == 1
    assert rig.emu.applied_mA == pytest.approx(1.0)


def test_rig_bus_off_stops_state_applies_zero_and_resumes(rig: Rig) -> None:
    for _ in range(30):
        rig.step(1.0)
    rig.emu.bus_off(0.05)
    for _ in range(50):
        rig.step(1.0)  # the controller would keep commanding: the bridge must still apply 0 mA
    stale = rig.applied[-35:]  # from 10 ms after the last encoder frame
    assert all(s & G.NO_POSITION for _, s in stale) and all(u == 0.0 for u, _ in stale)
    assert rig.bridge.counts["sensor_timeouts"] == 1
    for _ in range(20):
        rig.step(1.0)
    b = rig.bridge.snapshot()
    assert rig.applied[-1] == (1.0, G.OK) and not b["sensor_stale"]
    assert b["driver_bus_off_reports"] == 1 and b["driver_bus_off_count"] == 1
    assert b["lost_encoder"] == 50 % 16  # the counter shows the outage modulo 16
    assert b["estimator_resets"] == 1


def test_dropped_sensor_frames_are_counted_exactly() -> None:
    r = Rig({"drop_rate": 0.1})
    try:
        for _ in range(1000):
            r.step(1.0)
        b, dropped = r.bridge.snapshot(), r.emu.dropped_by_kind
        assert dropped["encoder"] > 50
        for kind in ("encoder", "pressures", "supply"):
            assert b[f"lost_{kind}"] == dropped[kind] and b[f"rx_{kind}"] == r.emu.sent_by_kind[kind]
        assert b["lost_status"] == 0  # the driver's own status is never dropped
        # The estimator steps over lost samples: x2 stays on the true velocity (1 mA: 13.4 mm/s).
        assert r.states[-1].x2 == pytest.approx(r.emu.plant.x2, rel=0.02)
    finally:
        r.close()


def test_silent_bus_is_reopened() -> None:
    r = Rig(silence_timeout=0.05)
    try:
        for _ in range(10):
            r.step(0.0)
        r.emu.bus_off(0.3)
        for _ in range(300):
            r.step(0.0)
        assert r.bridge.counts["silence_resets"] >= 1 and r.bridge.counts["reopens"] >= 1
        for _ in range(150):  # reopen back-off has grown to 0.2 s meanwhile
            r.step(0.0)
        assert not r.bridge.sensor_stale and r.bridge.bus is not None
    finally:
        r.close()


def test_stroke_limit_safe_stop_disables_the_driver() -> None:
    # Only the bridge's guard watches the stroke here; the stopped piston rings +-19 um about the limit.
    r = Rig(emu_overrides={"stroke_limit": 0.0}, limits=GuardLimits(0.01, 10.0, 0.05, stroke_hysteresis=1e-3))
    try:
        k = 0
        while not r.guard.fault and k < 3000:
            r.step(8.0)
            k += 1
        assert r.guard.fault and abs(r.bridge.x1) > LIMITS.stroke_limit
        r.step(8.0)
        r.step(8.0)
        assert r.applied[-1] == (0.0, G.FAULT) and r.emu.applied_mA == 0.0
        assert not r.emu.cmd_enable  # VALVE_CMD enable = 0 while latched
        r.bridge.clear_fault()
        r.step(-1.0)
        assert not r.emu.cmd_enable  # one frame with enable 0 (the driver's reset edge) ...
        r.step(-1.0)
        r.step(-1.0)
        assert r.emu.cmd_enable and r.emu.applied_mA == pytest.approx(-1.0)  # ... then retracting is allowed
    finally:
        r.close()


def _threaded_run(wall_s: float = 0.6) -> tuple[dict, RigEmulator]:
    """start()/stop() on the real clock against an emulator thread: the bridge's snapshot and the emulator."""
    import threading

    ch = f"eha_bridge_{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    emu = RigEmulator(emu_bus, {"disturbance_enabled": False}, codec=CODEC)
    guard = ValveGuard(LIMITS)
    th = threading.Thread(target=emu.run, kwargs={"duration": wall_s + 0.4}, daemon=True)
    th.start()
    bridge = CanBridge(lambda: can.Bus(interface="virtual", channel=ch), CODEC, guard,
                       on_state=lambda s: guard.command(0.5, bridge.clock()))
    bridge.start()
    threading.Event().wait(wall_s)
    bridge.stop()
    th.join()
    emu_bus.shutdown()
    return bridge.snapshot(), emu


def test_threads_send_every_frame_and_leave_the_valve_neutral() -> None:
    """start()/stop() on the real clock: every VALVE_CMD received, none lost, last frames 0 mA / enable 0."""
    b, emu = _threaded_run()
    assert b["valve_sent"] == emu.stats["valve_cmds"] > 0 and emu.stats["cmd_gaps"] == 0
    assert b["states"] > 0 and b["lost_encoder"] == 0
    assert emu.cmd_mA == 0.0 and not emu.cmd_enable  # neutral frames at stop


def test_a_failing_callback_stops_the_io_thread_with_the_valve_neutral_and_says_why() -> None:
    """An exception in the I/O thread (here the state callback's) is not lost with the thread: the valve
    gets its neutral frames, `io_error` says why, and the error is logged."""
    ch = f"eha_bridge_{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    emu = RigEmulator(emu_bus, {"disturbance_enabled": False}, codec=CODEC)
    th = threading.Thread(target=emu.run, kwargs={"duration": 1.0}, daemon=True)
    th.start()
    logged: list[tuple[str, str]] = []
    guard = ValveGuard(LIMITS)
    seen: list[StateSample] = []

    def on_state(s: StateSample) -> None:
        seen.append(s)
        guard.command(0.5, bridge.clock())
        if len(seen) == 50:
            raise RuntimeError("callback failed")

    bridge = CanBridge(lambda: can.Bus(interface="virtual", channel=ch), CODEC, guard, on_state=on_state,
                       log=lambda level, text: logged.append((level, text)))
    bridge.start()
    th.join()
    bridge._thread.join(timeout=5.0)
    try:
        assert not bridge._thread.is_alive() and len(seen) == 50
        assert bridge.snapshot()["io_error"] == "CAN I/O thread stopped: RuntimeError: callback failed"
        assert ("error", "CAN I/O thread stopped: RuntimeError: callback failed; valve sent to neutral") in logged
        assert emu.cmd_mA == 0.0 and not emu.cmd_enable
    finally:
        bridge.stop()
        emu_bus.shutdown()


@pytest.mark.timing
def test_threads_run_at_rate_and_lock_to_the_encoder() -> None:
    """The rates of the two threads of one process (one GIL, shared cores): a measurement of the machine."""
    b, _emu = _threaded_run()
    assert 400 < b["valve_sent"] < 0.65 * 1000 + 10
    assert b["tx_rate_hz"] == pytest.approx(1000.0, rel=0.2)
    # Locked 0.8 ms after the encoder frames: mean |phase error| measured 26-81 us (random phase: 250 us).
    assert b["tx_phase_error_us"] < 175.0


# ----- the ROS node in-process (virtual bus): topics, live guard parameters, summary ---------------
def test_node_in_process_topics_params_and_summary(tmp_path: Path) -> None:
    import threading

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from eha_control.nodes.can_bridge_node import CanBridgeNode
    from eha_control.nodes.executor import poll_loop
    from eha_control.nodes.qos import EHA_QOS

    ch = f"eha_node_{uuid.uuid4().hex}"
    summary = tmp_path / "bridge.json"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    emu = RigEmulator(emu_bus, {"disturbance_enabled": False}, codec=CODEC)
    emu_thread = threading.Thread(target=emu.run, kwargs={"duration": 30.0}, daemon=True)
    emu_thread.start()
    rclpy.init(args=["--ros-args", "-p", "interface:=virtual", "-p", f"channel:={ch}",
                     "-p", f"summary_path:={summary}"])
    got: dict[str, list] = {"state": [], "applied": [], "diag": []}
    try:
        node = CanBridgeNode()
        test = rclpy.create_node("bridge_test")
        pub = test.create_publisher(Float64, "/eha/valve_current", EHA_QOS)
        test.create_subscription(JointState, "/eha/state", lambda m: (got["state"].append(m),
                                 pub.publish(Float64(data=1.0))), EHA_QOS)
        test.create_subscription(Float64, "/eha/applied_current", lambda m: got["applied"].append(m.data), EHA_QOS)
        test.create_subscription(DiagnosticArray, "/diagnostics", lambda m: got["diag"].append(m), 10)
        ex = SingleThreadedExecutor()  # the test node
        ex.add_node(test)
        spin = threading.Thread(target=ex.spin, daemon=True)
        spin.start()
        node_ex = SingleThreadedExecutor()  # the bridge, driven as runner.run drives it
        node_ex.add_node(node)
        stop = threading.Event()
        loop = threading.Thread(target=poll_loop, daemon=True,
                                args=(node.poll, lambda t: node_ex.spin_once(timeout_sec=t), lambda: not stop.is_set()))
        loop.start()

        def wait_for(cond: Callable[[], bool], timeout: float = 15.0) -> bool:
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end:
                time.sleep(0.02)
            return cond()

        for level in ("warn", "info", "error", "info"):  # one node logs at every level, from one method
            node.log(level, f"log check at {level}")
        assert wait_for(lambda: len(got["state"]) > 300 and 1.0 in got["applied"][-50:])
        m = got["state"][-1]
        assert m.name == ["piston"] and abs(m.header.stamp.sec - time.time()) < 5  # system-clock stamps
        # The piston moves out, at most at the 1 mA flow velocity, 13.4 mm/s (the mean averages the
        # undamped hydraulic ringing; in one process the emulator thread and the nodes share the GIL, so a
        # late command trips the 6 ms watchdog now and then: how often, and so how much lower the mean
        # is, depends on the machine: 3.8 mm/s on a loaded one)
        v_mean = sum(x.velocity[0] for x in got["state"][-200:]) / 200
        assert abs(m.effort[0]) < node.A * 21e6 and 0.0 < v_mean < 0.02
        assert wait_for(lambda: any(st.name == "eha/can_bridge" for d in got["diag"] for st in d.status))
        res = node.set_parameters([Parameter("current_limit", value=0.5)])
        assert res[0].successful
        assert wait_for(lambda: got["applied"][-1] == pytest.approx(0.5))
        assert not node.set_parameters([Parameter("interface", value="socketcan")])[0].successful
        stop.set()
        loop.join(timeout=5)
        ex.shutdown()
        node_ex.shutdown()
        spin.join(timeout=5)
        node.on_shutdown()
        node.destroy_node()
        test.destroy_node()
    finally:
        if rclpy.ok():
            rclpy.shutdown()
        emu.stop()
        emu_thread.join(timeout=5)
        emu_bus.shutdown()
    out = json.loads(summary.read_text())
    assert out["node"] == "can_bridge_node" and out["frames"]["valve_sent"] > 300
    assert out["frames"]["lost"] == {"encoder": 0, "pressures": 0, "supply": 0, "status": 0}
    assert out["published"]["/eha/state"] == out["can"]["states"] - out["counts"]["state_before_start"] > 300
    # held back during the 0.5 s start gate (how many reach the node in it is the machine's rate: 87 loaded)
    assert out["counts"]["state_before_start"] > 0
    assert emu.stats["valve_cmds"] == out["frames"]["valve_sent"] and emu.stats["cmd_gaps"] == 0
    assert not emu.cmd_enable  # neutral frames at shutdown


# ----- separate processes: udp_multicast inside a private network namespace ----------------------
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def netns() -> Iterator[str]:
    reason = netns_tools.unavailable()
    if reason:
        pytest.skip(reason)
    try:
        with netns_tools.namespace(f"ehatest{os.getpid()}") as name:
            yield name
    except RuntimeError as exc:
        pytest.skip(f"needs root for a network namespace: {exc}")


def _can_run(netns: str, tmp_path: Path, duration: float, *extra: str) -> dict:
    """./eha.sh run --mode can --with-emulator in the namespace: the run's summary.json."""
    bag = tmp_path / "can.mcap"
    r = subprocess.run(["ip", "netns", "exec", netns, sys.executable, "-m", "eha_control.tools.cli", "run",
                        "--mode", "can", "--case", "4", "--duration", str(duration), "--with-emulator",
                        "--can-interface", "udp_multicast", "--can-channel", netns_tools.group(), "--record", str(bag),
                        *extra],
                       env=netns_tools.env(), cwd=ROOT, capture_output=True, text=True, timeout=120 + 10 * duration)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "can.d" / "summary.json").read_text())
    emu_log = (tmp_path / "can.d" / "rig_emulator.log").read_text()[-3000:]
    assert "emulator" in s["can"], f"{json.dumps(s['can'])}; stderr: {r.stderr[-3000:]}; rig_emulator.log: {emu_log!r}"
    return s


@pytest.mark.parametrize("compose", [False, True], ids=["separate", "composed"])
def test_graph_over_udp_multicast_in_netns(netns: str, tmp_path: Path, compose: bool) -> None:
    """./eha.sh run --mode can --with-emulator, separate processes or --compose (bridge, DOB and controller
    in chain_node): frame counters of both sides agree, nothing lost, everything published recorded (the
    run exits 0 only then)."""
    s = _can_run(netns, tmp_path, 2.0, *(("--compose",) if compose else ()))
    assert (tmp_path / "can.d" / "chain_node.log").exists() == compose
    can_s = s["can"]
    b, e = can_s["bridge"], can_s["emulator"]
    assert json.loads((tmp_path / "can.d" / "can_bridge_node.json").read_text())["can"]["final_counters"]
    why = json.dumps(can_s)
    assert b["valve_sent"] > 0 and e["valve_cmds"] == b["valve_sent"] and e["cmd_gaps"] == 0, why
    # The emulator runs at normal priority: on a loaded machine it overruns and re-bases, sending fewer
    # frames; however many it sends, each one arrives.
    assert b["rx_encoder"] > 0 and b["lost_encoder"] == 0 and b["lost_pressures"] == 0, why
    assert can_s["agree"], why
    assert s["published"]["/eha/state"] > 0
    assert all(s["bag_counts"].get(t) == n for t, n in s["published"].items()), why


@pytest.mark.timing
def test_graph_over_udp_multicast_tracks_in_netns(netns: str, tmp_path: Path) -> None:
    """The CAN graph's tracking over 2-3 s, a measurement of the machine's 1 kHz scheduling: 10 s runs
    measured 0.017-0.078 mm on an idle 2-core VM, 0.16-2.0 mm without the idle-state bound; one 50 ms
    0 mA burst costs ~0.2 mm over a 1 s window, so 0.5 mm fails a starved or broken loop, not one stall."""
    s = _can_run(netns, tmp_path, 3.0)
    assert s["rms_err_mm"] < 0.5, json.dumps(s["can"])


def test_killed_chain_leaves_the_valve_at_zero_in_netns(netns: str, tmp_path: Path) -> None:
    """SIGKILL of the composed chain (bridge, DOB, controller in one process): its CAN I/O child settles the
    bus at 0 mA, then disables the driver; the run fails and says which process died. The time from the
    kill to the settling is `./eha.sh bench`'s chain_kill_zero figure (the same trial), not asserted here."""
    trial = netns_tools.kill_trial(netns, tmp_path / "kill.d")
    assert trial.returncode == 1 and "chain_node exited with code -9" in trial.stderr, trial.stderr
    assert any(r[1] != 0.0 for r in trial.before)  # the chain was driving the valve
    # the I/O child's watchdog (no command for watchdog_timeout) or its pipe's end (the kernel closes a dead
    # process's files after unmapping its memory: 9 ms once for the chain), whichever comes first, settles
    # the bus at 0 mA for good, and the child's last frames disable the driver (neutral)
    assert trial.safe(), trial.after[-5:]
    assert trial.settled_index() < len(trial.after) - 1  # more than the one last frame: a held 0 mA


def test_bridge_node_rides_through_rig_bus_off_in_netns(netns: str, tmp_path: Path) -> None:
    """Bridge node and emulator processes; the emulator goes bus-off for 0.3 s; the bridge resumes."""
    group = netns_tools.group()
    emu_json, br_json, br_log = tmp_path / "emu.json", tmp_path / "bridge.json", tmp_path / "bridge.log"
    env = {**netns_tools.env(), "ROS_DOMAIN_ID": str(100 + os.getpid() % 100)}
    with open(br_log, "w") as log:
        br = subprocess.Popen(["ip", "netns", "exec", netns, str(BIN / "can_bridge_node"), "--ros-args",
                               "-p", "interface:=udp_multicast", "-p", f"channel:={group}",
                               "-p", f"summary_path:={br_json}"], env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60.0
        while "CAN bridge on" not in br_log.read_text():  # started (bus open, I/O thread running)
            assert br.poll() is None and time.monotonic() < deadline, br_log.read_text()
            time.sleep(0.1)
        emu = subprocess.run(["ip", "netns", "exec", netns, str(BIN / "rig_emulator"), "--can-interface",
                              "udp_multicast", "--can-channel", group, "--duration", "3", "--bus-off", "1.0:0.3",
                              "--summary", str(emu_json)], env=env, capture_output=True, text=True, timeout=60)
        assert emu.returncode == 0, emu.stderr
    finally:
        br.send_signal(signal.SIGINT)
        br.wait(timeout=30)
    c = json.loads(br_json.read_text())["can"]
    assert c["sensor_timeouts"] >= 1 and c["driver_bus_off_reports"] == 1, c
    assert c["rx_encoder"] > 1000 and c["states"] > 1000 and c["bus_open"] is False  # closed at shutdown
    assert c["lost_encoder"] > 0  # the outage shows in the counters (300 frames, modulo 16)
    e = json.loads(emu_json.read_text())
    assert e["bus_off_events"] == 1 and e["valve_cmds"] > 1000 and e["lost_rx_bus_off"] > 200


@pytest.mark.parametrize("stamp_ns, values", [(0, (0.0, 0.0, 0.0)), (1765690000123456789, (0.0123, -0.5, 1234.5)),
                                              (999_999_999, (-0.05, math.inf, -1e9))])
def test_pre_serialized_state_and_applied_equal_rclpy(stamp_ns: int, values: tuple[float, float, float]) -> None:
    """The bridge node's pre-serialized /eha/state and /eha/applied_current are rclpy's own bytes."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from eha_control.bag import cdr
    from eha_control.bag.cdr_templates import Float64Cdr, JointStateCdr

    js, f64 = JointStateCdr("piston"), Float64Cdr()
    js.serialize(42, 1.0, 2.0, 3.0)  # a previous message leaves nothing behind
    data = js.serialize(stamp_ns, *values)
    ref = JointState(name=["piston"], position=[values[0]], velocity=[values[1]], effort=[values[2]])
    ref.header.stamp.sec, ref.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    assert data == serialize_message(ref)
    assert cdr.joint_state(data) == (stamp_ns, *values)
    assert f64.serialize(values[0]) == serialize_message(Float64(data=values[0]))
    assert cdr.float64(f64.serialize(values[2])) == values[2]


def test_can_mode_gives_dob_and_controller_the_chain_priority():
    """`./eha.sh run --mode can`: DOB and controller get can_bridge_node's chain_rt_priority (docs/rig.md)."""
    import argparse

    from eha_control.tools import can_run
    from eha_control.tools.graph import run_params

    args = argparse.Namespace(case="4", params=None, realtime=True, duration=1.0, can_interface="virtual",
                              can_channel="x")
    params = run_params(args)
    assert params["controller_node"]["rt_priority"] > 0  # the sim graph's default
    params["can_bridge_node"]["chain_rt_priority"] = 0
    reason = can_run.prepare(args, params)
    assert reason and "in-process" in reason  # virtual cannot reach an emulator: refused with the reason
    assert params["dob_node"]["rt_priority"] == params["controller_node"]["rt_priority"] == 0
