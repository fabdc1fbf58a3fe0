"""ROS-free emulator of the EHA test rig on a CAN bus (servo-valve driver + sensors + plant).

`RigEmulator` owns an `EHAPlant` and a python-can bus. Each `step(dt)` it reads the pending
VALVE_CMD frames, applies each fresh command through the driver's enable, watchdog, latched
fault and current limit (in realtime from its arrival within the period, by the frame's receive
timestamp, as a driver that applies commands as they come; stepped from the period's start), advances
the plant by dt, then sends ENCODER and PRESSURES
(every step), DRIVER_STATUS and SUPPLY (at their DBC cycle times, 10 ms), quantized by the DBC resolution. Optional
realism and faults: sensor noise (plant_node noise_* parameters), sensor-frame latency in steps,
random drop of sensor frames, a stuck encoder and bus-off periods.

Parameters are `load_params(params_file)['plant_node']`, overlaid (with `plant_profile=True`, as the CLI
does: `./eha.sh rig` and `run --with-emulator`) by the plant_node section of the `plant_profile` file
(config/rig_like.yaml by default: an emulated rig has a rig's effects), by an optional `rig_emulator`
section of that file and then by `overrides`; the emulator-only keys and their defaults are in the
`rig_emulator` section of config/eha.yaml. In-process (tests) the plant is plant_node's unless asked.

CLI: `rig_emulator [--can-interface I --can-channel C --bitrate B --duration S --params FILE
--bus-off T:D --stuck-encoder T:D --drop-rate F --latency-steps N --summary FILE --trace CSV]` (also
`./eha.sh rig`; `--trace`: the current the plant got in each step, the fixture's truth beside a bag).
Bus defaults come from the can_bridge_node section of the parameters (socketcan can0, 1 Mbit/s), so
the emulator and the bridge agree; on a bench without the rig use vcan0 or a CAN adapter. The
`virtual` interface is in-process only (tests); udp_multicast only inside a private network
namespace (DESIGN.md). On a bus that echoes its own frames (udp_multicast) those are skipped undecoded.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import random
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from eha_control.canbus.codec import DriverStatus, FrameError, RigCodec
from eha_control.canbus.e2e import CounterCheck, next_counter
from eha_control.canbus.sockets import readable, set_rx_buffer
from eha_control.canbus.udp_filter import drop_own_frames
from eha_control.config import ConfigError, config_file, load_params, read_overlay
from eha_control.model.eha import EHAParams
from eha_control.param_specs import rig_inconsistency
from eha_control.rt.loop import hold_cpu_dma_latency, set_nice, set_realtime_priority
from eha_control.tools.can_run import READY_LINE
from eha_control.tools.errors import OneLineParser
from eha_sim.plant import EHAPlant, RigEffects, SensorModel

_MAX_RX_PER_STEP = 1000
MAX_STALLS = 1000  # overrun runs kept with their times (the count, `overruns`, is complete)


def emulator_params(params_file: str | os.PathLike | None = None, profile: bool = False) -> dict[str, Any]:
    """The emulator's parameters: plant_node of `params_file` (over config/eha.yaml); if `profile`, the
    plant_node section of the `plant_profile` file (config/rig_like.yaml by default: the rig effects) over
    that; then its own section."""
    all_params = load_params(params_file)
    plant, own = all_params["plant_node"], all_params["rig_emulator"]
    profile_file = str(own.get("plant_profile", "")) if profile else ""
    if profile_file:
        try:
            path = config_file(profile_file) if os.sep not in profile_file else profile_file
        except FileNotFoundError:
            raise ConfigError(f"plant_profile '{profile_file}': no such file in config/") from None
        plant = {**plant, **read_overlay(path)[1].get("plant_node", {})}
    base = {**plant, **own}
    reason = rig_inconsistency(base)
    if reason:
        raise ConfigError(f"plant_profile {profile_file}: {reason}")
    return base


class RigEmulator:
    """Servo-valve driver, encoder, pressure and supply sensors of the rig, around an EHAPlant."""

    def __init__(
        self,
        bus: can.BusABC,
        overrides: dict[str, Any] | None = None,
        params_file: str | os.PathLike | None = None,
        codec: RigCodec | None = None,
        plant_profile: bool = False,
    ) -> None:
        overrides = dict(overrides or {})
        base = emulator_params(params_file, plant_profile)
        unknown = set(overrides) - set(base) - set(EHAParams.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown rig emulator parameters: {sorted(unknown)}")
        self.params: dict[str, Any] = {**base, **overrides}
        p = self.params
        self.bus = bus
        self.codec = codec or RigCodec()
        self.plant = EHAPlant(EHAParams.from_dict(p), int(p["substeps"]), RigEffects.from_dict(p))
        self.sensors = SensorModel.from_dict(p)
        self.watchdog_timeout = float(p["watchdog_timeout"])
        self.current_limit = float(p["current_limit"])
        self.stroke_limit = float(p["stroke_limit"])
        self.drop_rate = float(p["drop_rate"])
        self.latency_steps = int(p["latency_steps"])
        self.oil_temp = float(p["oil_temp"])
        self.noise_ps = float(p["noise_ps"])
        self.bus_off_report = float(p["bus_off_report"])
        self.require_counter_progress = bool(p["require_counter_progress"])
        # frames sent at their own period: the parameter, else the DBC's GenMsgCycleTime, else 10 ms
        self.period = {kind: float(p[f"{kind}_period"]) or (self.codec.cycle_time(kind) if self.codec.has(kind)
                                                             else None) or 0.01 for kind in ("supply", "status")}
        self._rng = random.Random(int(p["fault_seed"]))
        self._noise_rng = random.Random(int(p.get("noise_seed", 1)) + 1)

        self.t = 0.0  # emulator (simulation) time [s]
        self.k = 0  # steps taken
        self.cmd_mA = 0.0  # latest fresh command
        self.cmd_enable = False
        self.applied_mA = 0.0
        self.status_bits = 0
        self.fault = False
        self.cmd_checks = CounterCheck(self.codec.counter_modulo("valve"))
        self._t_cmd: float | None = None  # time of the last fresh command
        self._watchdog = True
        self._flags = 0  # CMD_ERROR / CMD_SEQ since the previous status frame
        self._bad_cmd_frames = 0
        self._bus_off_count = 0
        self._bus_off_until = -math.inf
        self._stuck: tuple[float, float] | None = None
        self.stuck_sensor = False
        self._next_t: dict[str, float | None] = dict.fromkeys(self.period)  # None: first one on the first step
        self._tx_counter = {kind: 0 for kind in ("encoder", "pressures", "supply", "status")}
        self._delay: deque[tuple[int, can.Message]] = deque()
        self._stop = threading.Event()
        # `--trace`: per step (its start [s], the current at its start and at its end [mA], the fraction of the
        # period at which the last command took effect (-1: none), the position then sent [m]); None: not
        # recorded. The fixture's truth beside a bag's recorded current.
        self.trace: list[tuple[float, float, float, float, float]] | None = None
        # realtime: each run of overrun steps as [wall-clock time of its first deadline (s), its lag (ms)]
        self.stalls: list[list[float]] = []
        self._later: list[tuple[float, float, bool]] = []  # realtime: commands that arrived after the period's end
        self.sent_by_kind = {kind: 0 for kind in self._tx_counter}
        self.dropped_by_kind = {kind: 0 for kind in ("encoder", "pressures", "supply")}
        self.stats: dict[str, int] = {
            "steps": 0, "sent": 0, "received": 0, "valve_cmds": 0, "dropped": 0, "malformed": 0,
            "unknown": 0, "ignored": 0, "stale_cmds": 0, "cmd_gaps": 0, "lost_rx_bus_off": 0,
            "lost_tx_bus_off": 0, "send_errors": 0, "watchdog_trips": 0, "faults": 0,
            "bus_off_events": 0, "overruns": 0, "own_frames": 0,
        }
        # Frames this emulator sends: a bus that echoes them (udp_multicast) hands them back; skip undecoded.
        self._own_ids = {self.codec.frame_id(k) for k in self._tx_counter if self.codec.has(k)}
        self._kind_by_id = {self.codec.frame_id(k): k for k in self.sent_by_kind if self.codec.has(k)}
        self._valve_id = self.codec.frame_id("valve")
        self._t_valve: tuple[float, float] | None = None  # wall (monotonic) time of the first / last VALVE_CMD
        self._scheduled: list[tuple[float, str, float]] = []  # (emulator time, fault, argument)
        self.echo_filtered = False  # its own frames dropped in the kernel (udp_multicast, set by main)
        # "is a frame queued?" on the bus's socket, so a step asks no python-can receive that returns None; None
        # for a bus without a descriptor (python-can's virtual bus): `_receive` then asks `recv(timeout=0)`
        self._queued: Callable[[], bool] | None
        try:
            self._queued = readable(bus)
        except (NotImplementedError, AttributeError, OSError, ValueError):
            self._queued = None

    # ----- faults ---------------------------------------------------------------------------
    @property
    def stuck_sensor(self) -> bool:
        """Encoder frozen: position and velocity keep the value at the time it got stuck; counter still runs."""
        return self._stuck_flag

    @stuck_sensor.setter
    def stuck_sensor(self, value: bool) -> None:
        self._stuck_flag = bool(value)
        if not value:
            self._stuck = None

    def bus_off(self, duration: float) -> None:
        """Go bus-off now for `duration` seconds: nothing sent or received; reported in status afterwards."""
        self._bus_off_until = self.t + float(duration)
        self._bus_off_count += 1
        self.stats["bus_off_events"] += 1
        self._delay.clear()

    def schedule(self, t: float, fault: str, arg: float = 0.0) -> None:
        """Inject `fault` at emulator time t: 'bus_off' (arg = duration [s]), 'stuck' (arg 1 on, 0 off)."""
        if fault not in ("bus_off", "stuck"):
            raise ValueError(f"unknown fault '{fault}' (bus_off, stuck)")
        self._scheduled.append((float(t), fault, float(arg)))
        self._scheduled.sort()

    def _run_schedule(self) -> None:
        while self._scheduled and self._scheduled[0][0] <= self.t + 1e-12:
            _, fault, arg = self._scheduled.pop(0)
            if fault == "bus_off":
                self.bus_off(arg)
            else:
                self.stuck_sensor = bool(arg)

    @property
    def valve_rate_hz(self) -> float:
        """Mean VALVE_CMD arrival rate [Hz] between the first and the last one (wall clock)."""
        if self._t_valve is None or self._t_valve[1] <= self._t_valve[0]:
            return math.nan
        return (self.stats["valve_cmds"] - 1) / (self._t_valve[1] - self._t_valve[0])

    @property
    def is_bus_off(self) -> bool:
        return self.t < self._bus_off_until - 1e-12

    # ----- one period -----------------------------------------------------------------------
    def step(self, dt: float, period_start: float | None = None) -> None:
        """One driver/sensor period: receive commands, apply them, advance the plant by dt, send frames.

        `period_start` (realtime: the perf_counter time this period began, one period before the step's
        deadline) places each VALVE_CMD in the period at its arrival (the frame's receive timestamp): the
        current before it acts until then, the new one from then on, on the plant's RK4 substep grid, as a
        driver that applies each command as it arrives. None (stepped, tests): every command received acts
        from the period's start."""
        self._run_schedule()
        bus_off = self.is_bus_off
        events = self._receive(bus_off, period_start, dt)
        t_start = self.t
        self._apply()
        u_start, switch = self.applied_mA, -1.0
        if not events:
            self.plant.advance(self.applied_mA, dt)
        else:
            n, done = self.plant.substeps, 0
            h = dt / n
            for frac, current, enable in events:
                j = min(n, max(done, round(frac * n)))
                if j > done:
                    self.plant.advance(self.applied_mA, (j - done) * h, j - done)
                    done = j
                self._command(current, enable, t_start + j * h)
                self._apply()
                switch = j / n
            if done < n:
                self.plant.advance(self.applied_mA, (n - done) * h, n - done)
        self.t += dt
        self.k += 1
        self.stats["steps"] += 1
        x1, x2 = self.plant.x1, self.plant.x2
        if self.stroke_limit > 0.0 and abs(x1) > self.stroke_limit and x1 * x2 > 0.0 and not self.fault:
            self.fault = True
            self.stats["faults"] += 1
        x1_sent = self._transmit(dt, bus_off)
        if self.trace is not None:
            self.trace.append((t_start, u_start, self.applied_mA, switch, x1_sent))

    def _command(self, current: float, enable: bool, t: float) -> None:
        """A fresh VALVE_CMD takes effect at emulator time t [s]."""
        if enable and not self.cmd_enable:
            self.fault = False  # enable edge clears a latched fault
        self.cmd_mA, self.cmd_enable, self._t_cmd = current, enable, t

    def _receive(self, bus_off: bool, period_start: float | None, dt: float) -> list[tuple[float, float, bool]]:
        """Read the pending frames. Stepped (period_start None): each fresh VALVE_CMD takes effect now, [] is
        returned. Realtime: the fresh commands that arrived by the period's end, as (fraction of the period at
        their arrival, 0 for one before its start, current [mA], enable), in arrival order, for `step` to apply;
        one that arrived after the period's end (read by a step that woke late) waits for the next period."""
        valve_id = self._valve_id
        queued = self._queued
        arrived = self._later  # (perf_counter time of arrival, current [mA], enable)
        self._later = []
        if period_start is not None:
            wall_minus_perf = time.time() - time.perf_counter()  # receive timestamps are wall-clock times
        for _ in range(_MAX_RX_PER_STEP):
            if queued is not None and not queued():  # nothing queued: no receive call that returns None
                break
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            if bus_off:
                self.stats["lost_rx_bus_off"] += 1
                continue
            if msg.arbitration_id in self._own_ids and not msg.is_error_frame:
                self.stats["own_frames"] += 1
                continue
            self.stats["received"] += 1
            try:
                decoded = self.codec.decode(msg)
            except FrameError:
                self.stats["malformed"] += 1
                if msg.arbitration_id == valve_id:
                    self._bad_cmd_frames += 1
                    self._flags |= DriverStatus.CMD_ERROR
                continue
            if decoded is None:
                self.stats["unknown"] += 1
                continue
            kind, f = decoded
            if kind != "valve":
                self.stats["ignored"] += 1
                continue
            self.stats["valve_cmds"] += 1
            now = time.monotonic()
            self._t_valve = (self._t_valve[0] if self._t_valve else now, now)
            c = f["counter"]
            if c is not None:
                stale = self.cmd_checks.last.get("valve") == c
                gap = self.cmd_checks.update("valve", c)
                if gap or stale:
                    self._flags |= DriverStatus.CMD_SEQ
                self.stats["cmd_gaps"] += gap
                if stale and self.require_counter_progress:
                    self.stats["stale_cmds"] += 1
                    continue
            enable = bool(f.get("enable", True))
            if period_start is None:
                self._command(f["current_mA"], enable, self.t)
                continue
            arrived.append((msg.timestamp - wall_minus_perf if msg.timestamp else time.perf_counter(),
                            f["current_mA"], enable))
        if period_start is None:  # stepped: every command took effect as it was read
            return []
        events: list[tuple[float, float, bool]] = []
        for stamp, current, enable in arrived:
            frac = (stamp - period_start) / dt
            if frac > 1.0:
                self._later.append((stamp, current, enable))
            else:
                events.append((frac if frac > 0.0 else 0.0, current, enable))
        return events

    def _apply(self) -> None:
        """Driver logic: enable, watchdog, latched fault and current limit -> applied current and status bits."""
        bits = 0
        age = math.inf if self._t_cmd is None else self.t - self._t_cmd
        watchdog = age > self.watchdog_timeout + 1e-9
        if watchdog and not self._watchdog:
            self.stats["watchdog_trips"] += 1
        self._watchdog = watchdog
        u = 0.0
        if watchdog:
            bits |= DriverStatus.WATCHDOG
        elif self.cmd_enable:
            bits |= DriverStatus.ENABLED
            u = self.cmd_mA
        if self.fault:
            bits |= DriverStatus.FAULT
            u = 0.0
        if abs(u) > self.current_limit:
            bits |= DriverStatus.CURRENT_LIMIT
            u = math.copysign(self.current_limit, u)
        if self.t < self._bus_off_until + self.bus_off_report:
            bits |= DriverStatus.BUS_OFF
        self.applied_mA = u
        self.status_bits = bits
        self._cmd_age = age

    def _measure(self) -> tuple[float, float, float]:
        x1, x2, x3 = self.sensors.measure(*self.plant.state)
        if self._stuck_flag:
            if self._stuck is None:
                self._stuck = (x1, x2)
            x1, x2 = self._stuck
        return x1, x2, x3

    def _transmit(self, dt: float, bus_off: bool) -> float:
        """Send this step's frames; the position measured for the ENCODER frame [m]."""
        codec, ctr = self.codec, self._tx_counter
        x1, x2, x3 = self._measure()
        ps = self.plant.p.Ps
        sensor_frames: list[tuple[str, can.Message]] = [
            ("encoder", codec.encode_encoder(x1, ctr["encoder"], x2)),
            ("pressures", codec.encode_pressures(0.5 * ps + 0.5 * x3, 0.5 * ps - 0.5 * x3, ctr["pressures"])),
        ]
        if codec.has("supply") and self._due("supply"):
            meas_ps = ps + (self._noise_rng.gauss(0.0, self.noise_ps) if self.noise_ps else 0.0)
            sensor_frames.append(("supply", codec.encode_supply(meas_ps, ctr["supply"], self.oil_temp)))
        for kind, msg in sensor_frames:
            ctr[kind] = next_counter(ctr[kind], codec.counter_modulo(kind))
            if self.drop_rate > 0.0 and self._rng.random() < self.drop_rate:
                self.stats["dropped"] += 1
                self.dropped_by_kind[kind] += 1
                continue
            msg.timestamp = time.time()
            self._delay.append((self.k + self.latency_steps, msg))
        due: list[can.Message] = []
        while self._delay and self._delay[0][0] <= self.k:
            due.append(self._delay.popleft()[1])
        if codec.has("status") and self._due("status"):
            age_ms = min(255.0, round(self._cmd_age * 1000.0)) if math.isfinite(self._cmd_age) else 255.0
            due.append(codec.encode_status(self.applied_mA, self.status_bits | self._flags, ctr["status"],
                                           age_ms, self._bad_cmd_frames, self._bus_off_count))
            ctr["status"] = next_counter(ctr["status"], codec.counter_modulo("status"))
            self._flags = 0
        for msg in due:
            if bus_off:
                self.stats["lost_tx_bus_off"] += 1
                continue
            try:
                self.bus.send(msg)
            except can.CanError:
                self.stats["send_errors"] += 1
                continue
            self.stats["sent"] += 1
            decoded_kind = self._kind_of(msg)
            if decoded_kind:
                self.sent_by_kind[decoded_kind] += 1
        return x1

    def _due(self, kind: str) -> bool:
        """Whether a frame sent at its own period (SUPPLY, DRIVER_STATUS) is due this step; books the next."""
        nxt, period = self._next_t[kind], self.period[kind]
        if nxt is not None and self.t < nxt - 1e-9:
            return False
        nxt = self.t + period if nxt is None else nxt + period
        self._next_t[kind] = nxt if nxt > self.t else self.t + period  # re-base if behind
        return True

    def _kind_of(self, msg: can.Message) -> str | None:
        return self._kind_by_id.get(msg.arbitration_id)

    # ----- loops ----------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask `run` to return after the current step (thread/signal safe)."""
        self._stop.set()

    def run(self, duration: float | None = None, realtime: bool = True, dt: float | None = None) -> dict[str, int]:
        """Step until `duration` [s] (None = until `stop()`), paced by absolute deadlines if realtime.

        Simulation time advances by exactly dt per step; a step started more than one period late counts
        as an overrun, and after more than 100 ms of lag the schedule is re-based instead of catching up.
        """
        dt = dt or 1.0 / float(self.params.get("rate_hz", 1000.0))
        t0 = time.perf_counter()
        k = 0
        late = False
        n = None if duration is None else round(duration / dt)
        try:
            while not self._stop.is_set() and (n is None or k < n):
                if realtime:
                    deadline = t0 + k * dt
                    lag = time.perf_counter() - deadline
                    if lag < 0.0:
                        time.sleep(-lag)
                    elif lag > dt:
                        self.stats["overruns"] += 1
                        if not late and len(self.stalls) < MAX_STALLS:  # the first step of a stall
                            self.stalls.append([time.time() - lag, 1e3 * lag])
                        if lag > 0.1:
                            t0 = time.perf_counter() - k * dt
                    late = lag > dt
                self.step(dt, t0 + (k - 1) * dt if realtime else None)
                k += 1
        finally:  # a stop asked for before run() started ends it at once; the next run() starts afresh
            self._stop.clear()
        return self.stats


def write_trace(path: str, rows: list[tuple[float, float, float, float, float]]) -> None:
    """The `--trace` CSV: t [s] (the step's start, emulator time), u_start_mA and u_end_mA (the applied current
    at the period's start and end), switch (the fraction of the period at which the last command took effect,
    -1: none), x1_sent [m] (the ENCODER frame's position)."""
    with open(path, "w") as f:
        f.write("t,u_start_mA,u_end_mA,switch,x1_sent\n")
        f.writelines(f"{t:.6f},{u0:.6f},{u1:.6f},{sw:.4f},{x1:.9f}\n" for t, u0, u1, sw, x1 in rows)


def _bus_defaults(params_file: str | None) -> dict[str, Any]:
    """Bus settings of the bridge (can_bridge_node section), so both ends agree by default."""
    b = load_params(params_file).get("can_bridge_node", {})
    return {"interface": b.get("interface", "socketcan"), "channel": b.get("channel", "can0"),
            "bitrate": int(b.get("bitrate", 1_000_000)), "dbc": b.get("dbc_file") or None,
            "rx_buffer": int(b.get("rx_buffer_bytes", 0))}


def _fault_arg(text: str) -> tuple[float, float]:
    """argparse type of --bus-off / --stuck-encoder: 'T:D', both >= 0 [s]."""
    t, _, d = text.partition(":")
    try:
        out = float(t), float(d or 0.0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not T:D (start and duration in seconds)") from None
    if not all(math.isfinite(v) and v >= 0.0 for v in out):
        raise argparse.ArgumentTypeError(f"'{text}': T and D must be finite and >= 0")
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: run the rig emulator in real time on a python-can bus, print stats as JSON at exit;
    a bad argument, parameters file, bus or DBC is one line on stderr and exit code 2."""
    try:
        return _main(argv)
    except (ConfigError, can.CanError, OSError, ValueError, ImportError) as exc:
        print(f"rig_emulator: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str] | None) -> int:
    ap = OneLineParser(
        prog="rig_emulator",
        description="Emulate the EHA rig (valve driver, encoder, pressure sensors) on a CAN bus. Bus defaults "
                    "come from the can_bridge_node section of the parameters (socketcan can0), so the bridge "
                    "and the emulator agree. A bench without the rig: --can-channel vcan0. The 'virtual' "
                    "interface is in-process only; udp_multicast only inside a private network namespace.")
    ap.add_argument("--params", default=None, help="parameter YAML overlay (plant_node / rig_emulator / "
                                                   "can_bridge_node sections)")
    ap.add_argument("--can-interface", default=None, help="python-can interface (default: from --params)")
    ap.add_argument("--can-channel", default=None, help="CAN channel (default: from --params)")
    ap.add_argument("--bitrate", type=int, default=None, help="bit rate [bit/s] (default: from --params)")
    ap.add_argument("--duration", type=float, default=0.0, help="run time [s]; 0 = until Ctrl-C / SIGTERM")
    ap.add_argument("--dbc", default=None, help="CAN database (default: config/eha_rig.dbc)")
    ap.add_argument("--drop-rate", type=float, default=None, help="fraction of sensor frames to drop")
    ap.add_argument("--latency-steps", type=int, default=None, help="sensor frame latency [steps]")
    ap.add_argument("--bus-off", action="append", default=[], metavar="T:D", type=_fault_arg,
                    help="go bus-off at emulator time T [s] for D [s] (repeatable)")
    ap.add_argument("--stuck-encoder", action="append", default=[], metavar="T:D", type=_fault_arg,
                    help="freeze the encoder at time T [s] for D [s] (repeatable)")
    ap.add_argument("--summary", default=None, help="also write the JSON stats to this file")
    ap.add_argument("--trace", default=None, metavar="CSV",
                    help="write each step's applied current (at its start and end, and when it switched) and the "
                         "position sent, as CSV at exit (the fixture's truth beside a bag)")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="SCHED_FIFO priority of the loop (default: the rt_priority parameter; 0 = normal)")
    args = ap.parse_args(argv)

    bus_cfg = _bus_defaults(args.params)
    overrides: dict[str, Any] = {}
    if args.drop_rate is not None:
        overrides["drop_rate"] = args.drop_rate
    if args.latency_steps is not None:
        overrides["latency_steps"] = args.latency_steps
    bus = can.Bus(interface=args.can_interface or bus_cfg["interface"], channel=args.can_channel or bus_cfg["channel"],
                  bitrate=args.bitrate or bus_cfg["bitrate"])
    set_rx_buffer(bus, bus_cfg["rx_buffer"])
    try:
        emu = RigEmulator(bus, overrides, params_file=args.params, codec=RigCodec(args.dbc or bus_cfg["dbc"]),
                          plant_profile=True)
        emu.echo_filtered = drop_own_frames(bus, emu._own_ids)  # its own frames dropped in the kernel
        prio = int(emu.params["rt_priority"]) if args.rt_priority is None else args.rt_priority
        why = set_realtime_priority(prio)
        if why and why != "disabled":
            print(f"rig_emulator: rt priority {prio} not applied: {why}", file=sys.stderr)
        why = set_nice(int(emu.params["nice"]))
        if why:
            print(f"rig_emulator: nice {emu.params['nice']} not applied: {why}", file=sys.stderr)
        why = hold_cpu_dma_latency(int(emu.params["cpu_dma_latency"]))
        if why:
            print(f"rig_emulator: cpu_dma_latency {emu.params['cpu_dma_latency']} us not held: {why}", file=sys.stderr)
        for t, d in args.bus_off:
            emu.schedule(t, "bus_off", d)
        for t, d in args.stuck_encoder:
            emu.schedule(t, "stuck", 1.0)
            emu.schedule(t + d, "stuck", 0.0)
        # SIGINT and SIGTERM end the run after the current step, then the stats are printed. Installed
        # explicitly: a process started in the background of a script inherits SIGINT ignored, and Python
        # then raises no KeyboardInterrupt (the emulator of `./eha.sh run --with-emulator` did not stop).
        old = {}
        if threading.current_thread() is threading.main_thread():
            old = {sig: signal.signal(sig, lambda *_: emu.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
        if args.trace:
            emu.trace = []
        gc.collect()
        gc.freeze()  # the start-up heap (DBC, codec, plant) is never scanned again: collections stay short
        print(READY_LINE, file=sys.stderr, flush=True)  # on the bus: `run --with-emulator` starts the graph now
        try:
            emu.run(args.duration or None, realtime=True)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
        rate = emu.valve_rate_hz
        out = {"t": round(emu.t, 6), "x1": emu.plant.x1, "valve_rate_hz": None if math.isnan(rate) else rate,
               "cpu_s": time.process_time(), "echo_filtered": emu.echo_filtered, **emu.stats, "stalls": emu.stalls}
        text = json.dumps(out)
        print(text, file=sys.stdout, flush=True)
        if args.summary:
            with open(args.summary, "w") as f:
                f.write(text + "\n")
        if args.trace and emu.trace is not None:
            write_trace(args.trace, emu.trace)
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
