"""What the CAN path does with samples that come late, bunched or not at all (no timing asserted: the
bridge runs on a simulated clock, the emulator is stepped by hand, the pipe records are written by hand).

- Bunched frames: every encoder sample becomes a state, in order, each with the pressures sent after it.
- A missed period: the VALVE_CMD of a period without a new command carries the previous command (the
  guard holds it up to its watchdog), and the next sample's command goes out in the period after it.
- The I/O child's records: every state and every applied current reaches the node, in order.
"""
from __future__ import annotations

import uuid

import can
import pytest

from eha_control.canbus import io as can_io
from eha_control.canbus.bridge import BridgeConfig, CanBridge, StateSample
from eha_control.canbus.codec import RigCodec
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_sim.rig_emulator import RigEmulator

DT = 1e-3
CODEC = RigCodec()
LIMITS = GuardLimits(watchdog_timeout=0.006, current_limit=10.0, stroke_limit=0.05)


class Bench:
    """Emulator and bridge on one virtual channel; the test decides when each side runs."""

    def __init__(self, **cfg: float) -> None:
        ch = f"eha_timing_{uuid.uuid4().hex}"
        self.t = 0.0
        self.buses = [can.Bus(interface="virtual", channel=ch)]
        self.emu = RigEmulator(self.buses[0], {"disturbance_enabled": False}, codec=CODEC)
        self.states: list[StateSample] = []
        self.applied: list[tuple[float, GuardStatus]] = []
        self.guard = ValveGuard(LIMITS)

        def open_bus() -> can.BusABC:
            self.buses.append(can.Bus(interface="virtual", channel=ch))
            return self.buses[-1]

        self.bridge = CanBridge(open_bus, CODEC, self.guard, BridgeConfig(**cfg), on_state=self.states.append,
                                on_applied=lambda u, s: self.applied.append((u, s)),
                                clock=lambda: self.t, wall=lambda: 1e9 + self.t)
        assert self.bridge.open()

    def emulate(self, periods: int = 1) -> None:
        for _ in range(periods):
            self.emu.step(DT)
        self.t = self.emu.t

    def close(self) -> None:
        self.bridge.stop()
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_bunched_frames_give_every_sample_in_order_with_its_own_pressures(bench: Bench) -> None:
    bench.emu.plant.reset(x2=0.05)  # moving at 50 mm/s: every period's sample differs
    sent = []
    for _ in range(5):  # five periods of frames reach the bridge's socket before it reads any
        bench.emulate()
        sent.append(bench.emu.plant.state)
    bench.bridge.poll(flush=False)
    got = bench.states
    assert len(got) == 5 and bench.bridge.counts["states_unpaired"] == 0
    assert [s.stamp_ns for s in got] == sorted(s.stamp_ns for s in got)
    q_x1, q_p = CODEC.resolution("encoder", "x1"), CODEC.resolution("pressures", "pa")
    for s, (x1, _x2, x3) in zip(got, sent):  # each state carries its own period's position and pressures
        assert s.x1 == pytest.approx(x1, abs=q_x1)
        assert s.x3 == pytest.approx(x3, abs=2 * q_p)
    assert len({s.x1 for s in got}) == 5  # the piston moved: five distinct samples, none repeated


def test_an_encoder_frame_waits_for_its_pressures_then_goes_without_them() -> None:
    b = Bench(pair_timeout=0.0003)
    try:
        b.emulate()
        b.bridge.poll(flush=False)
        assert len(b.states) == 1 and b.bridge.counts["states_unpaired"] == 0
        # the next period's encoder frame alone (its pressures frame lost): it waits, then goes without it
        enc = CODEC.encode_encoder(0.001, 1)
        enc.timestamp = 1e9 + b.t
        b.buses[0].send(enc)
        b.bridge.poll(flush=False)
        assert len(b.states) == 1  # waiting for its pressures
        assert b.bridge.pair_deadline == pytest.approx(b.t + 0.0003)
        b.t += 0.0004
        b.bridge.poll(flush=False)
        assert len(b.states) == 2 and b.bridge.counts["states_unpaired"] == 1
        assert b.states[-1].x1 == pytest.approx(0.001) and b.states[-1].x3 == b.states[0].x3  # latest pressures
    finally:
        b.close()


def test_a_missed_period_repeats_the_previous_command_then_the_next_one_goes_out(bench: Bench) -> None:
    """The rule for a period without a new command: the valve keeps the previous one (up to the guard's
    watchdog, then 0 mA); the next command is applied from the next period on."""
    for u in (1.0, 2.0, None, 3.0):  # the third period's sample was not answered
        bench.emulate()
        bench.bridge.poll()
        if u is not None:
            bench.guard.command(u, bench.t)
        bench.bridge.tx_step(bench.t)
    assert [u for u, _ in bench.applied] == [1.0, 2.0, 2.0, 3.0]
    assert all(s == GuardStatus.OK for _, s in bench.applied)
    for _ in range(7):  # no command for longer than the watchdog: 0 mA
        bench.emulate()
        bench.bridge.poll()
        bench.bridge.tx_step(bench.t)
    held = [u for u, _ in bench.applied[4:]]
    assert held[:5] == [3.0] * 5 and held[-1] == 0.0
    assert bench.applied[-1][1] & GuardStatus.WATCHDOG
    bench.emulate()
    assert bench.emu.cmd_mA == 0.0  # the driver got the 0 mA frames


def test_pipe_records_hand_on_every_state_and_applied_current_in_order() -> None:
    states: list[StateSample] = []
    applied: list[tuple[float, GuardStatus]] = []
    io = can_io.ChildProcessIo({"interface": "virtual", "channel": "unused"}, None, {}, LIMITS, BridgeConfig(),
                               on_state=states.append, on_applied=lambda u, s: applied.append((u, s)))
    child = io.child_conn  # the child's end of the pipe (the process is never started)
    ap = can_io._APPLIED.pack
    for k in range(10):  # a state with the applied currents sent before it, as _child_main writes them
        child.send_bytes(b"".join((can_io.T_STATE, can_io._STATE.pack(k, 1e-3 * k, 0.0, 1e5),
                                   ap(0.1 * k, int(GuardStatus.OK)), ap(0.1 * k + 0.05, int(GuardStatus.OK)))))
    child.send_bytes(b"".join((can_io.T_APPLIED, *(ap(9.0 + 0.1 * j, int(GuardStatus.WATCHDOG)) for j in range(3)))))
    assert io.drain(1) == 1 and len(states) == 1 and len(applied) == 2  # one record at a time when asked
    while io.drain():
        pass
    assert [s.stamp_ns for s in states] == list(range(10))
    assert len(applied) == 23 and applied[-1] == (pytest.approx(9.2), GuardStatus.WATCHDOG)
    assert io.records == {"states": 10, "applied": 23}
    child.close()
    io.drain()
    assert io.closed


@pytest.mark.parametrize("sample_clock", [True, False])
def test_a_late_sample_keeps_its_sample_time(sample_clock: bool) -> None:
    """Sample 5's frames reach the bridge only with sample 6's (one period late, a bunch): with the sample
    clock (the default) each state is stamped on its own period, so the controller evaluates the reference at
    the instant the position was measured; with arrival stamps sample 5 carries sample 6's time."""
    b = Bench(sample_clock=sample_clock)
    try:
        b.emu.plant.reset(x2=0.05)
        for k in range(10):
            b.emulate()
            if k != 5:
                b.bridge.poll(flush=True)
        stamps = [s.stamp_ns for s in b.states]
        assert len(stamps) == 10 and b.bridge.counts["states_unpaired"] == 0
        assert b.bridge.counts["encoder_gaps"] == 1  # the late frame is still counted, by its arrival
        assert b.bridge.snapshot()["encoder_gap_max_ms"] == pytest.approx(2.0)
        steps = [round((s - stamps[0]) / 1e6, 3) for s in stamps]  # [periods]; 1e9 s + t keeps ~0.1 us
        if sample_clock:
            assert steps == [float(k) for k in range(10)]
        else:
            assert steps == [0, 1, 2, 3, 4, 6, 6, 7, 8, 9]
    finally:
        b.close()
