"""RigEmulator on an in-process python-can `virtual` bus pair (no traffic leaves the process)."""
from __future__ import annotations

import copy
import json
import math
import time
import uuid
from collections.abc import Iterator

import can
import pytest

from eha_control.canbus.codec import DriverState, DriverStatus, RigCodec
from eha_control.canbus.e2e import CounterCheck, next_counter
from eha_sim.rig_emulator import RigEmulator, main

DT = 1e-3
CODEC = RigCodec()


def channel() -> str:
    return f"eha_test_{uuid.uuid4().hex}"


class Controller:
    """Test-side controller node: sends VALVE_CMD, collects decoded frames (with the step they arrived)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.counter = 0
        self.frames: list[tuple[int, str, dict]] = []
        self.checks = CounterCheck()

    def send(self, current_mA: float, enable: bool = True, advance: bool = True) -> None:
        self.bus.send(CODEC.encode_valve(current_mA, self.counter, enable))
        if advance:
            self.counter = next_counter(self.counter)

    def collect(self, k: int) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            kind, f = CODEC.decode(msg)
            self.checks.update(kind, f["counter"])
            self.frames.append((k, kind, f))

    def of(self, kind: str) -> list[tuple[int, dict]]:
        return [(k, f) for k, kk, f in self.frames if kk == kind]


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = channel()
    rig = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    ctl = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    yield rig, ctl
    rig.shutdown()
    ctl.shutdown()


def make(buses, **overrides) -> tuple[RigEmulator, Controller]:
    rig, ctl = buses
    # DRIVER_STATUS every step (the DBC's 10 ms cycle is test_status_and_supply_follow_the_dbc_cycle's):
    # these tests read the driver's decisions step by step from it
    return RigEmulator(rig, {"status_period": 0.001, **overrides}, codec=CODEC), Controller(ctl)


def run(emu: RigEmulator, ctl: Controller, steps: int, current: float | None = 2.0, **kw) -> None:
    """`steps` periods: controller sends (unless current is None), emulator steps, controller reads."""
    for _ in range(steps):
        if current is not None:
            ctl.send(current, **kw)
        emu.step(DT)
        ctl.collect(emu.k)


def fitted_velocity(samples: list[tuple[int, dict]], k0: int) -> float:
    """Least-squares slope of encoder x1 over the step index (k >= k0), in m/s."""
    pts = [(k * DT, f["x1"]) for k, f in samples if k >= k0]
    n = len(pts)
    tm = sum(t for t, _ in pts) / n
    xm = sum(x for _, x in pts) / n
    return sum((t - tm) * (x - xm) for t, x in pts) / sum((t - tm) ** 2 for t, _ in pts)


@pytest.mark.parametrize("u", [2.0, -2.0, 0.5])
@pytest.mark.parametrize("disturbance", [False, True])
def test_constant_command_moves_piston_at_flow_gain_velocity(buses, u: float, disturbance: bool) -> None:
    emu, ctl = make(buses, disturbance_enabled=disturbance)
    run(emu, ctl, 400, u)
    p = emu.plant.p
    v_pred = p.g * math.sqrt(p.Ps) * u / p.alpha  # x3 ~ 0 without load: x2 = g sqrt(Ps) u / alpha
    v = fitted_velocity(ctl.of("encoder"), 50)
    assert math.copysign(1.0, v) == math.copysign(1.0, u)
    # Without load the fit over ~50 cycles of the undamped 0.9 kHz hydraulic ripple is exact to 1e-3
    # (measured 2e-6). With the paper's disturbance, x3 = d/A (up to 0.62 MPa) changes
    # sqrt(Ps - sgn(u) x3) by up to 1.5 % (measured -0.8 %): allow 2 %.
    assert v == pytest.approx(v_pred, rel=0.02 if disturbance else 1e-3)
    _, status = ctl.of("status")[-1]
    assert status["applied_mA"] == pytest.approx(u) and status["state"] == DriverState.OK
    assert status["status_bits"] == DriverStatus.ENABLED and status["cmd_age_ms"] == 0
    # Pressures: x3 = PA - PB and PA + PB = Ps, within the 100 Pa resolution of each sensor.
    _, prs = ctl.of("pressures")[-1]
    assert prs["x3"] == pytest.approx(emu.plant.x3, abs=100.0)
    assert prs["pa"] + prs["pb"] == pytest.approx(p.Ps, abs=100.0)
    _, sup = ctl.of("supply")[-1]
    assert sup["ps"] == pytest.approx(p.Ps, abs=50.0) and sup["oil_temp"] == pytest.approx(40.0)
    assert len(ctl.of("supply")) == 40  # 10 ms cycle over 400 ms
    assert ctl.checks.total_lost == 0 and emu.stats["malformed"] == 0


def test_encoder_is_quantized_to_dbc_resolution(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 30, 1.234)
    for _, f in ctl.of("encoder"):
        assert abs(f["x1"] / 1e-7 - round(f["x1"] / 1e-7)) < 1e-6
    _, f = ctl.of("encoder")[-1]
    assert abs(f["x1"] - emu.plant.x1) <= 0.5e-7 + 1e-15
    assert f["x2"] == pytest.approx(emu.plant.x2, abs=0.5e-4 + 1e-12)


def test_watchdog_zeroes_current_when_commands_stop(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 1, None)
    _, first = ctl.of("status")[0]  # before any command: watchdog, 0 mA, age "none"
    assert first["status_bits"] & DriverStatus.WATCHDOG and first["applied_mA"] == 0 and first["cmd_age_ms"] == 255
    run(emu, ctl, 50, 2.0)
    k_last_cmd = emu.k
    run(emu, ctl, 60, None)
    statuses = [(k, f) for k, f in ctl.of("status") if k > k_last_cmd]
    tripped = [k for k, f in statuses if f["status_bits"] & DriverStatus.WATCHDOG]
    # The last command was read at the start of step k_last_cmd; the driver holds it while its age is
    # <= watchdog_timeout (config: 8 ms), so the first 0 mA step is timeout/dt + 1 steps later.
    assert tripped[0] - k_last_cmd == round(emu.watchdog_timeout / DT) + 1
    for k, f in statuses:
        if k < tripped[0]:
            assert f["applied_mA"] == pytest.approx(2.0) and f["cmd_age_ms"] == k - k_last_cmd
        else:
            assert f["applied_mA"] == 0.0 and f["state"] == DriverState.WATCHDOG
    assert emu.stats["watchdog_trips"] == 1  # the start-up state (no command yet) is not a trip
    # No flow: the piston stops (only the undamped hydraulic ripple, a few um, remains).
    xs = [f["x1"] for k, f in ctl.of("encoder") if k > tripped[0] + 5]
    assert max(xs) - min(xs) < 20e-6


def test_repeated_counter_is_stale_and_trips_watchdog(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 20, 2.0)
    run(emu, ctl, 30, 2.0, advance=False)  # same counter every frame: frozen controller
    _, status = ctl.of("status")[-1]
    assert status["status_bits"] & DriverStatus.WATCHDOG and status["status_bits"] & DriverStatus.CMD_SEQ
    assert emu.stats["stale_cmds"] == 29 and emu.applied_mA == 0.0


def test_current_limit_and_enable(buses) -> None:
    emu, ctl = make(buses)
    run(emu, ctl, 5, -15.0)
    _, st = ctl.of("status")[-1]
    assert st["applied_mA"] == pytest.approx(-10.0) and st["state"] == DriverState.CURRENT_LIMIT
    run(emu, ctl, 5, 3.0, enable=False)
    _, st = ctl.of("status")[-1]
    assert st["applied_mA"] == 0.0 and st["state"] == DriverState.DISABLED


def test_stroke_limit_latches_fault_until_enable_edge(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 450, 10.0)  # 0.134 m/s: passes +50 mm after ~0.37 s
    _, st = ctl.of("status")[-1]
    assert st["state"] == DriverState.FAULT and st["applied_mA"] == 0.0 and emu.stats["faults"] == 1
    run(emu, ctl, 5, -2.0)  # still latched: a command alone does not clear it
    assert ctl.of("status")[-1][1]["state"] == DriverState.FAULT
    run(emu, ctl, 2, 0.0, enable=False)
    run(emu, ctl, 50, -2.0)  # enable edge clears; retracting does not re-trip
    _, st = ctl.of("status")[-1]
    assert st["state"] == DriverState.OK and st["applied_mA"] == pytest.approx(-2.0)
    assert emu.plant.x2 < 0.0


def test_drop_rate_gives_counter_gaps(buses) -> None:
    emu, ctl = make(buses, drop_rate=0.2, fault_seed=3)
    run(emu, ctl, 1000, 1.0)
    emu.drop_rate = 0.0
    run(emu, ctl, 20, 1.0)  # a last frame of each stream closes trailing gaps
    for kind in ("encoder", "pressures", "supply"):
        assert ctl.checks.lost[kind] == emu.dropped_by_kind[kind], kind
    assert ctl.checks.lost["status"] == 0  # status frames are not sensor frames
    assert emu.stats["dropped"] == sum(emu.dropped_by_kind.values())
    assert 0.15 < emu.dropped_by_kind["encoder"] / 1000 < 0.25
    assert len(ctl.of("encoder")) == 1020 - emu.dropped_by_kind["encoder"]


def test_drop_rate_is_reproducible(buses) -> None:
    counts = []
    for _ in range(2):
        ch = channel()
        with can.Bus(interface="virtual", channel=ch) as rig:
            emu = RigEmulator(rig, {"drop_rate": 0.1, "fault_seed": 11}, codec=CODEC)
            for _ in range(300):
                emu.step(DT)
            counts.append(dict(emu.dropped_by_kind))
    assert counts[0] == counts[1] and counts[0]["encoder"] > 0


def test_bus_off_stops_frames_then_recovers(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 20, 2.0)
    n_before = len(ctl.frames)
    k_off = emu.k
    emu.bus_off(0.05)
    run(emu, ctl, 50, 2.0)
    assert len(ctl.frames) == n_before  # nothing sent during bus-off
    assert emu.stats["lost_rx_bus_off"] == 50 and emu.stats["lost_tx_bus_off"] > 0
    assert emu.applied_mA == 0.0 and emu.stats["watchdog_trips"] == 1  # no commands reach the driver
    run(emu, ctl, 5, 2.0)
    after = [(k, f) for k, f in ctl.of("status") if k > k_off]
    assert after and after[0][0] == k_off + 51  # first frame right after recovery
    st = after[-1][1]
    assert st["status_bits"] & DriverStatus.BUS_OFF and st["bus_off_count"] == 1
    assert st["applied_mA"] == pytest.approx(2.0) and not st["status_bits"] & DriverStatus.WATCHDOG
    # Frames produced during bus-off carry counters, so the receiver sees a gap (50 mod 16 = 2).
    assert ctl.checks.lost["encoder"] == 50 % 16
    run(emu, ctl, 100, 2.0)  # BUS_OFF bit is reported for bus_off_report = 0.1 s after recovery
    assert not ctl.of("status")[-1][1]["status_bits"] & DriverStatus.BUS_OFF


def test_stuck_encoder_freezes_value_but_counter_runs(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 50, 2.0)
    emu.stuck_sensor = True
    run(emu, ctl, 50, 2.0)
    stuck = [f for k, f in ctl.of("encoder") if k > 50]
    assert len({f["x1"] for f in stuck}) == 1 and len({f["x2"] for f in stuck}) == 1
    assert emu.plant.x1 - stuck[0]["x1"] > 1e-3  # the piston kept moving
    assert ctl.checks.lost["encoder"] == 0  # the counter does not reveal a stuck sensor
    emu.stuck_sensor = False
    run(emu, ctl, 1, 2.0)
    assert ctl.of("encoder")[-1][1]["x1"] == pytest.approx(emu.plant.x1, abs=1e-7)


def test_latency_delays_sensor_frames(buses) -> None:
    emu, ctl = make(buses, latency_steps=3, disturbance_enabled=False)
    truth = {}
    for _ in range(30):
        ctl.send(2.0)
        emu.step(DT)
        truth[emu.k] = emu.plant.x1
        ctl.collect(emu.k)
    enc = ctl.of("encoder")
    assert enc[0][0] == 4  # sampled at step 1, sent at step 4
    for k, f in enc:
        assert f["x1"] == pytest.approx(truth[k - 3], abs=1e-7)
    assert ctl.of("status")[0][0] == 1  # the driver's own status is not delayed


def test_noise_on_encoder(buses) -> None:
    emu, ctl = make(buses, noise_x1=2e-6, noise_seed=5, disturbance_enabled=False)
    errs = []
    for _ in range(400):
        emu.step(DT)
        ctl.collect(emu.k)
        errs.append(ctl.of("encoder")[-1][1]["x1"] - emu.plant.x1)
    std = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert 1.6e-6 < std < 2.4e-6


def test_malformed_commands_are_counted_and_reported(buses) -> None:
    emu, ctl = make(buses, disturbance_enabled=False)
    run(emu, ctl, 5, 2.0)
    good = CODEC.encode_valve(5.0, ctl.counter)
    ctl.bus.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(good.data[:6]), dlc=6))
    bad = bytearray(good.data)
    bad[0] ^= 1
    ctl.bus.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bad))
    ctl.bus.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))
    emu.step(DT)
    ctl.collect(emu.k)
    _, st = ctl.of("status")[-1]
    assert emu.stats["malformed"] == 2 and emu.stats["unknown"] == 1
    assert st["bad_frames"] == 2 and st["status_bits"] & DriverStatus.CMD_ERROR
    assert st["applied_mA"] == pytest.approx(2.0)  # corrupted 5 mA never applied
    run(emu, ctl, 1, 2.0)
    assert not ctl.of("status")[-1][1]["status_bits"] & DriverStatus.CMD_ERROR  # flag is per status frame


def _paced(buses) -> float:
    """A realtime run of 0.1 s (100 steps, every one sent): the wall time it took [s]."""
    emu, ctl = make(buses)
    t0 = time.perf_counter()
    stats = emu.run(0.1, realtime=True)
    elapsed = time.perf_counter() - t0
    ctl.collect(emu.k)
    assert stats["steps"] == 100 and emu.t == pytest.approx(0.1)
    assert len(ctl.of("encoder")) == 100
    return elapsed


def test_run_realtime_paces_steps(buses) -> None:
    assert _paced(buses) > 0.098  # never ahead of real time (the last step at 99 ms)


def test_a_step_held_up_is_counted_and_kept_as_a_stall(buses) -> None:
    """A step that takes 8 ms (a stalled CPU) is counted as overruns and kept as [start, lag] in `stalls`."""
    emu, _ctl = make(buses)
    step, held = emu.step, []

    def slow_step(dt: float, period_start: float | None = None) -> None:
        if emu.k == 20:
            held.append(time.time())
            time.sleep(0.008)
        step(dt, period_start)

    emu.step = slow_step  # type: ignore[method-assign]
    stats = emu.run(0.05, realtime=True)
    # the run of late steps that the held step begins (a step that was itself late starts it earlier)
    around = [s for s in emu.stalls if held[0] - 0.010 <= s[0] <= held[0] + 0.002]
    assert around, emu.stalls
    assert stats["overruns"] >= 6  # 8 ms held: the next 6 deadlines at least pass before the steps catch up
    assert stats["overruns"] >= len(emu.stalls) >= 1  # one entry per run of overrun steps


@pytest.mark.timing
def test_run_realtime_keeps_up(buses) -> None:
    assert _paced(buses) < 0.5


def test_unknown_override_rejected(buses) -> None:
    with pytest.raises(ValueError, match="unknown"):
        RigEmulator(buses[0], {"drop_rat": 0.1}, codec=CODEC)


def test_main_cli_runs_on_virtual_bus(capsys) -> None:
    # --rt-priority 0: in-process, SCHED_FIFO 60 and its 5 s RLIMIT_RTTIME would stay with the test worker,
    # and a later test computing 5 s without blocking would end it (SIGXCPU)
    assert main(["--can-interface", "virtual", "--can-channel", channel(), "--duration", "0.05",
                 "--drop-rate", "0.5", "--rt-priority", "0"]) == 0
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert stats["steps"] == 50 and stats["sent"] > 0 and stats["dropped"] > 0


def test_status_and_supply_follow_the_dbc_cycle(buses):
    """Default cadence: ENCODER and PRESSURES every step, DRIVER_STATUS and SUPPLY every 10 ms (DBC
    GenMsgCycleTime): 3.2 frames/ms with VALVE_CMD, ~40 % of 1 Mbit/s instead of ~52 %."""
    rig, ctl_bus = buses
    emu, ctl = RigEmulator(rig, {}, codec=CODEC), Controller(ctl_bus)
    assert emu.period["status"] == pytest.approx(CODEC.cycle_time("status")) == pytest.approx(0.01)
    run(emu, ctl, 100)
    assert emu.sent_by_kind["encoder"] == emu.sent_by_kind["pressures"] == 100
    assert emu.sent_by_kind["status"] == emu.sent_by_kind["supply"] == 10
    assert len(ctl.of("status")) == 10


def test_cli_stops_on_sigint_even_when_started_with_it_ignored(tmp_path) -> None:
    """A process started in the background of a script inherits SIGINT ignored; the emulator still ends
    on SIGINT (as `./eha.sh run --with-emulator` stops it) and writes its stats."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    summary = tmp_path / "emu.json"
    t_spawn = time.monotonic()
    proc = subprocess.Popen([str(Path(sys.executable).parent / "rig_emulator"), "--can-interface", "virtual",
                             "--can-channel", channel(), "--summary", str(summary)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        t0 = time.monotonic()
        while not _sigint_handled(proc.pid):  # running, its handlers installed
            assert proc.poll() is None and time.monotonic() - t0 < 60.0, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    wall = time.monotonic() - t_spawn
    assert proc.returncode == 0, err
    printed, written = json.loads(out), json.loads(summary.read_text())
    assert printed == written  # one record, on stdout and in the file
    # Steps paced by absolute deadlines, never ahead of real time: at most one per DT of the process's
    # life (the SIGINT may even come before the first step: 0 is right); simulated time is steps * DT
    assert 0 <= printed["steps"] <= wall / DT + 1 and printed["t"] == pytest.approx(printed["steps"] * DT, abs=1e-6)
    assert printed["received"] == printed["valve_cmds"] == 0  # nothing else on its own virtual channel


def _sigint_handled(pid: int) -> bool:
    """SIGINT caught (a handler installed) by process `pid`: bit 1 of SigCgt in /proc/<pid>/status."""
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) & (1 << (2 - 1)))
    return False


def _plant_copy(emu: RigEmulator):
    """An independent copy of the emulator's plant, in its state."""
    return copy.deepcopy(emu.plant)


def _arriving_at(monkeypatch, emu: RigEmulator, arrival_perf: float) -> None:
    """Every frame the emulator reads carries this receive time (the virtual bus stamps at send)."""
    wall = time.time() - time.perf_counter() + arrival_perf
    recv = emu.bus.recv

    def stamped(timeout: float | None = None) -> can.Message | None:
        msg = recv(timeout)
        if msg is not None:
            msg.timestamp = wall
        return msg

    monkeypatch.setattr(emu.bus, "recv", stamped)


def test_a_command_acts_from_its_arrival_within_the_period(buses, monkeypatch) -> None:
    """Realtime stepping: a VALVE_CMD that arrived 0.4 of the way into the period holds the previous current
    until then and its own from then on, on the RK4 substep grid; bit-exact against the plant advanced in those
    two pieces."""
    emu, ctl = make(buses)
    run(emu, ctl, 50, current=1.0)  # stepped: each command acts from its period's start
    ref = _plant_copy(emu)
    period_start = time.perf_counter() - 10 * DT
    _arriving_at(monkeypatch, emu, period_start + 0.4 * DT)
    ctl.send(3.0)
    emu.trace = []
    emu.step(DT, period_start)
    n = emu.plant.substeps
    j = round(0.4 * n)
    ref.advance(1.0, j * DT / n, j)
    ref.advance(3.0, (n - j) * DT / n, n - j)
    assert emu.plant.state == ref.state
    assert emu.trace[-1][1:4] == (1.0, 3.0, j / n)


def test_a_command_that_arrived_after_the_period_acts_in_the_next(buses, monkeypatch) -> None:
    """A step that woke late reads a VALVE_CMD that arrived 0.3 of a period after its period's end: that period
    keeps the previous current to its end, the next one switches 0.3 of the way in (bit-exact)."""
    emu, ctl = make(buses)
    run(emu, ctl, 50, current=1.0)
    ref = _plant_copy(emu)
    period_start = time.perf_counter() - 10 * DT
    _arriving_at(monkeypatch, emu, period_start + 1.3 * DT)
    ctl.send(3.0)
    emu.step(DT, period_start)
    ref.advance(1.0, DT)
    assert emu.plant.state == ref.state and emu.applied_mA == 1.0
    emu.step(DT, period_start + DT)
    n = emu.plant.substeps
    j = round(0.3 * n)
    ref.advance(1.0, j * DT / n, j)
    ref.advance(3.0, (n - j) * DT / n, n - j)
    assert emu.plant.state == ref.state and emu.applied_mA == 3.0
