"""`CanBridge.run_answering`, the composed chain's CAN loop with `chain_io` (no timing asserted: the bridge
runs on python-can's in-process virtual bus, the rig emulator is stepped by hand).

- Every state is answered before the next frame is read, and its VALVE_CMD carries that answer.
- Bunched frames: each sample answered and sent in order.
- A period without a state: the guard's current (the last command) goes out, 0 mA once its watchdog ran out.
"""
from __future__ import annotations

import uuid

import can
import pytest

from eha_control.canbus.bridge import BridgeConfig, CanBridge, StateSample
from eha_control.canbus.codec import RigCodec
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_sim.rig_emulator import RigEmulator

DT = 1e-3
CODEC = RigCodec()
LIMITS = GuardLimits(watchdog_timeout=0.006, current_limit=10.0, stroke_limit=0.05)
STEP_MA = 0.01  # the k-th answer commands k * STEP_MA [mA] (a multiple of the DBC's 0.001 mA resolution)


class SimClock:
    """The bridge's clock, independent of the machine's speed: it moves when the bridge sleeps, and by `tick`
    on each reading (0: only by sleeping)."""

    def __init__(self, tick: float = 0.0) -> None:
        self.t, self.tick = 0.0, tick

    def __call__(self) -> float:
        self.t += self.tick
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


class Answering:
    """Emulator and bridge on one virtual channel; the bridge's answer commands the guard with its count."""

    def __init__(self, clock: SimClock, **cfg: float | bool) -> None:
        self.clock = clock
        ch = f"eha_answering_{uuid.uuid4().hex}"
        self.buses = [can.Bus(interface="virtual", channel=ch)]
        self.emu = RigEmulator(self.buses[0], {"disturbance_enabled": False}, codec=CODEC)
        self.states: list[StateSample] = []
        self.applied: list[tuple[float, GuardStatus]] = []
        self.answers: list[int] = []  # states emitted when each answer ran
        self.guard = ValveGuard(LIMITS)

        def open_bus() -> can.BusABC:
            self.buses.append(can.Bus(interface="virtual", channel=ch))
            return self.buses[-1]

        self.bridge = CanBridge(open_bus, CODEC, self.guard, BridgeConfig(**cfg), on_state=self.states.append,
                                on_applied=lambda u, s: self.applied.append((u, s)), clock=clock,
                                wall=lambda: 1e9 + clock.t, sleep=clock.sleep)
        assert self.bridge.open()

    def answer(self) -> None:
        """As the controller: a command for each new state, nothing without one."""
        if self.answers and self.answers[-1] == len(self.states):
            return
        self.answers.append(len(self.states))
        self.guard.command(STEP_MA * len(self.answers), self.clock.t)

    def valve_frames(self) -> list[float]:
        """The currents of the VALVE_CMD frames the emulator's bus holds, in order."""
        out = []
        while (msg := self.buses[0].recv(timeout=0)) is not None:
            decoded = CODEC.decode(msg)
            if decoded is not None and decoded[0] == "valve":
                out.append(decoded[1]["current_mA"])
        return out

    def close(self) -> None:
        self.bridge.stop()
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def rig():
    """Unlocked, on a clock that moves only when the bridge sleeps: no deadline passes while frames are queued."""
    r = Answering(SimClock(), tx_phase_lock=False)
    yield r
    r.close()


def until(cond, limit: int = 1_000_000):
    """running() for run_answering: True until `cond()` holds (or a hang guard of `limit` iterations)."""
    n = [0]

    def running() -> bool:
        n[0] += 1
        return not cond() and n[0] < limit
    return running


def test_every_bunched_sample_is_answered_before_the_next_and_sent_with_its_answer(rig: Answering) -> None:
    for _ in range(5):  # five periods of frames reach the bridge's socket before it reads any
        rig.emu.step(DT)
    rig.bridge.run_answering(rig.answer, lambda: None, until(lambda: len(rig.answers) >= 5))
    assert len(rig.states) == 5 and rig.bridge.counts["states_unpaired"] == 0
    assert rig.answers == [1, 2, 3, 4, 5]  # the k-th answer ran with k states emitted: one at a time
    assert rig.valve_frames() == pytest.approx([STEP_MA * k for k in range(1, 6)], abs=1e-9)  # each its own


def test_a_period_without_a_state_sends_the_held_command_then_zero_after_the_watchdog() -> None:
    rig = Answering(SimClock(tick=5e-5), tx_phase_lock=False)  # time passes as the bridge runs
    try:
        _held_then_zero(rig)
    finally:
        rig.close()


def _held_then_zero(rig: Answering) -> None:
    rig.emu.step(DT)
    rig.bridge.run_answering(rig.answer, lambda: None,
                             until(lambda: bool(rig.applied) and rig.applied[-1][1] & GuardStatus.WATCHDOG))
    assert len(rig.states) == 1 and rig.bridge.missed_deadlines >= 1
    sent = [u for u, _ in rig.applied]
    assert len(sent) >= 2  # the state's VALVE_CMD, then at least one without a state before the watchdog's
    assert sent[:-1] == pytest.approx([STEP_MA] * (len(sent) - 1))  # the held command: the only answer's
    assert sent[-1] == 0.0 and rig.applied[-1][1] & GuardStatus.WATCHDOG
    assert rig.valve_frames() == pytest.approx(sent, abs=1e-9)  # each one went out as a VALVE_CMD


def test_phase_locked_command_waits_for_its_instant_and_serves_before_it() -> None:
    clock = SimClock()
    rig = Answering(clock, tx_phase_lock=True, tx_offset=0.0008)
    events: list[str] = []
    rig.bridge.sleep = lambda s: events.append("sleep") or clock.sleep(s)
    rig.bridge.on_applied = lambda u, s: events.append("tx")
    try:
        for _ in range(3):
            rig.emu.step(DT)

        def answer() -> None:
            events.append("answer")
            rig.answer()

        rig.bridge.run_answering(answer, lambda: events.append("serve"), until(lambda: events.count("tx") >= 3))
        # each state: answered, the executor and the recorder served in the wait, then its VALVE_CMD at
        # tx_offset after the frame's arrival (a wait only if the answer and the serving took less)
        assert events[:12] == ["answer", "serve", "sleep", "tx"] * 3  # serving takes no time on this clock
        assert rig.valve_frames()[:3] == pytest.approx([STEP_MA * k for k in range(1, 4)], abs=1e-9)
    finally:
        rig.close()
