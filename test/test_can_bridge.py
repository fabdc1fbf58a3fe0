"""The CAN bridge core (canbus/bridge.py `CanBridge`) against the rig emulator on an in-process `virtual`
bus: the closed loop, the watchdog, bad frames, bus-off recovery, lost frames, the stroke stop (a
simulated clock), and its I/O thread started and stopped on the real clock."""
from __future__ import annotations

import math
import threading
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from eha_control.canbus.bridge import (
    CAN_ERR_BUSOFF,
    BridgeConfig,
    CanBridge,
    StateSample,
)
from eha_control.canbus.codec import DriverStatus, RigCodec
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_control.config import load_params
from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.observer import make_estimator
from eha_control.control.paper_cases import case_params
from eha_control.control.reference import Reference
from eha_sim.rig_emulator import RigEmulator
from eha_sim.simulate import metrics, simulate

DT = 1e-3
CODEC = RigCodec()
LIMITS = GuardLimits(watchdog_timeout=0.01, current_limit=10.0, stroke_limit=0.05)
G = GuardStatus

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)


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

    def step(self, u: float | Callable[[StateSample], float] | None) -> StateSample | None:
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
