"""ROS-free core of the CAN bridge: sensor frames -> state samples, guarded current -> VALVE_CMD frames.

`CanBridge(open_bus, codec, guard, config)` owns a python-can bus (opened, and re-opened after a
bus-off or a bus error, by the `open_bus` factory), a `RigCodec` and a `ValveGuard`:

- receive side (`poll`): every frame is decoded and accounted (per kind, rolling-counter gaps and
  repeats, CRC/DLC/range errors, unknown IDs, error frames, own echoes). Each ENCODER frame gives a
  sample: x1 from the encoder, x2 from the `VelocityEstimator` on x1 (or the encoder's velocity
  signal), stamped with the frame's receive time (system clock). Every sample is emitted, in order,
  as a `StateSample` with x3 = PA - PB: paired with the first PRESSURES frame that arrives after
  it, or, when the next ENCODER frame (a bunch) or `pair_timeout` comes first, with the latest
  pressures (`states_unpaired` counts those). Nothing is dropped for being old: the DOB, the
  velocity estimator and the flow adaptation need each sample, and the controller steps on each
  in order (the newest command is what the next VALVE_CMD carries). DRIVER_STATUS and SUPPLY are
  kept for diagnostics.
- transmit side (`tx_step`): the guard's output goes out as one VALVE_CMD per period with a rolling
  counter; enable = 0 while the guard has a latched fault and on shutdown (the valve to neutral).
- `start()` runs both on ONE thread: an absolute-deadline loop (deadlines t0 + k T, missed ones
  skipped and counted, as `rt_loop.DeadlineLoop`) that waits for frames in `bus.recv(timeout = time
  to the next deadline)` instead of sleeping and spinning. One thread means no GIL hand-over between
  a receive and a transmit thread and no busy-wait; TX jitter is one frame's handling (~50 us).
  With `tx_phase_lock` the deadline grid is pulled (by `tx_phase_gain` per frame) to `tx_offset`
  after each ENCODER frame, so the command computed from sample k leaves before the driver's next
  period: a constant one-sample delay instead of one or two depending on the two clocks' phase.
- supervision: bus-off (error frame with the SocketCAN bus-off flag, `bus.state == ERROR`, or
  `send_error_limit` consecutive send errors), receive errors and a silent bus close the bus and
  reopen it after a back-off that doubles up to `reopen_backoff_max`; nothing else restarts.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import can

from eha_control.canbus.codec import DriverStatus, FrameError, RigCodec
from eha_control.canbus.e2e import CounterCheck, next_counter
from eha_control.canbus.sample_clock import SampleClock
from eha_control.canbus.sockets import set_rx_buffer
from eha_control.canbus.udp_filter import drop_own_frames
from eha_control.canbus.valve_guard import GuardStatus, ValveGuard
from eha_control.param_specs import ENUMS
from eha_control.rt.stats import LoopStats

CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit in an error frame's arbitration ID (linux/can/error.h)
CAN_ERR_RESTARTED = 0x100  # controller restarted after bus-off
BUS_STATE_POLL_S = 1.0  # how often `bus.state` is read (some interfaces query the driver)
IDLE_S = 0.01  # longest wait while the bus is closed
RX_BATCH = 32  # frames handled per wake-up before the deadline is checked again
# FrameError.kind -> the counter of such frames
MALFORMED_COUNTER = {"dlc": "dlc_errors", "crc": "crc_errors", "remote": "remote_frames", "range": "range_errors"}
GAP_PERIODS = 1.5  # an ENCODER frame arriving more than this many periods after the one before is a gap
PHASE_AVG = 0.01  # running-mean weight of the reported |TX phase error| (~100 frames)
SENSOR_KINDS = ("encoder", "pressures", "supply", "status")


@dataclass
class BridgeConfig:
    """Bridge settings (the `can_bridge_node` parameters of config/eha.yaml, same names)."""

    rate_hz: float = 1000.0  # VALVE_CMD rate [Hz]
    encoder_period: float = 1e-3  # nominal encoder sample period [s] (estimator step)
    velocity_source: str = "estimator"  # estimator | encoder
    velocity_bandwidth_hz: float = 100.0  # estimator natural frequency [Hz] (critically damped)
    sensor_timeout: float = 0.01  # encoder/pressures older than this: no state, 0 mA [s]
    silence_timeout: float = 5.0  # no frame at all for this long: reopen the bus [s] (0 = off)
    send_timeout: float = 0.0005  # bus.send timeout [s]
    send_error_limit: int = 10  # consecutive send errors treated as bus-off
    reopen_backoff: float = 0.1  # first wait before reopening a closed bus [s]
    reopen_backoff_max: float = 2.0  # back-off doubles up to this [s]
    stamp_max_skew: float = 0.5  # frame timestamps further than this from the system clock are replaced [s]
    neutral_frames: int = 3  # 0 mA / enable 0 frames sent on shutdown
    rx_buffer_bytes: int = 4194304  # kernel receive buffer of socket buses [bytes] (0 = system default)
    tx_phase_lock: bool = True  # VALVE_CMD deadlines follow the ENCODER frames (else a free-running grid)
    tx_offset: float = 0.0008  # locked: deadline this long after each encoder frame's arrival [s]
    tx_phase_gain: float = 0.05  # locked: fraction of the phase error corrected per encoder frame
    pair_timeout: float = 0.0003  # an encoder sample waits this long for its PRESSURES frame [s]
    sample_clock: bool = True  # state stamps = ENCODER sample instants recovered from arrivals (else arrivals)
    sample_clock_window: int = 100  # ENCODER frames whose arrivals bound the sample grid [-]
    sample_clock_resync: float = 0.008  # a frame later than this behind the grid restarts it [s]

    def __post_init__(self) -> None:
        if self.velocity_source not in ENUMS["velocity_source"]:
            raise ValueError(f"velocity_source must be estimator or encoder, got '{self.velocity_source}'")
        if self.rate_hz <= 0.0 or self.encoder_period <= 0.0 or self.velocity_bandwidth_hz <= 0.0:
            raise ValueError("rate_hz, encoder_period and velocity_bandwidth_hz must be > 0")

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> BridgeConfig:
        """From a parameter dict (extra keys ignored)."""
        defaults = cls()
        return cls(**{f.name: type(getattr(defaults, f.name))(p[f.name]) for f in fields(cls) if f.name in p})


def phase_error(target: float, deadline: float, period: float) -> float:
    """Signed shift [s] that moves the deadline grid (deadline + k T) onto `target`, in [-T/2, T/2)."""
    return (target - deadline + 0.5 * period) % period - 0.5 * period


class VelocityEstimator:
    """Critically damped 2nd-order tracking differentiator (alpha-beta filter) on sampled position.

    Continuous model: x' = v + 2 wn (x1 - x), v' = wn^2 (x1 - x); the output is x' (not the
    integrator state v, which lags a ramp by 2 a/wn): x'/x1' = (2 wn s + wn^2)/(s + wn)^2, error
    s^2/(s + wn)^2, so on a sine of frequency f the error is about (f/fn)^2 of the velocity.
    Discretized with both poles at p = exp(-wn T): predict x- = x + T v, r = x1 - x-,
    x = x- + a r, v = v + (b/T) r with a = 1 - p^2, b = (1 - p)^2; the output v + (a - b/2) r/T
    has no steady-state error on a constant acceleration (the state v alone is off by a T (a/b - 1/2)).
    `update(x1, steps)` handles lost samples: steps = 1 + frames lost since the previous one.
    """

    def __init__(self, bandwidth_hz: float, period: float) -> None:
        self.period = period
        p = math.exp(-2.0 * math.pi * bandwidth_hz * period)
        self.alpha = 1.0 - p * p
        self.beta = (1.0 - p) ** 2
        self.gain_out = self.alpha - 0.5 * self.beta
        self.x: float | None = None
        self.v = 0.0

    def reset(self) -> None:
        """Forget the state (next sample re-initializes with v = 0)."""
        self.x = None
        self.v = 0.0

    def update(self, x1: float, steps: int = 1) -> float:
        """Velocity estimate [m/s] after position sample x1 [m], `steps` periods after the previous one."""
        if self.x is None:
            self.x, self.v = x1, 0.0
            return 0.0
        xp = self.x + steps * self.period * self.v
        r = x1 - xp
        self.x = xp + self.alpha * r
        self.v += self.beta / self.period * r
        return self.v + self.gain_out / self.period * r


class StateSample(NamedTuple):
    """One sensor sample: stamp [ns, system clock], x1 [m], x2 [m/s], x3 = PA - PB [Pa]."""

    stamp_ns: int
    x1: float
    x2: float
    x3: float


def _noop(*_: Any) -> None:
    return None


class CanBridge:
    """Sensor decoding, valve command output, fault accounting and bus recovery (see module doc)."""

    def __init__(
        self,
        open_bus: Callable[[], can.BusABC],
        codec: RigCodec,
        guard: ValveGuard,
        config: BridgeConfig | None = None,
        on_state: Callable[[StateSample], None] = _noop,
        on_applied: Callable[[float, GuardStatus], None] = _noop,
        log: Callable[[str, str], None] = _noop,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = config or BridgeConfig()
        if self.cfg.velocity_source == "encoder" and not codec.has("encoder", "x2"):
            raise ValueError("velocity_source 'encoder' but the DBC/name map has no encoder velocity signal")
        self.open_bus, self.codec, self.guard = open_bus, codec, guard
        self.on_state, self.on_applied, self.log = on_state, on_applied, log
        self.clock, self.wall, self.sleep = clock, wall, sleep
        self.period = 1.0 / self.cfg.rate_hz
        self.estimator = VelocityEstimator(self.cfg.velocity_bandwidth_hz, self.cfg.encoder_period)
        self.sample_clock = SampleClock(self.cfg.encoder_period, self.cfg.sample_clock_window,
                                        self.cfg.sample_clock_resync)
        self.bus: can.BusABC | None = None
        self.rx_buffer = 0  # effective kernel receive buffer [bytes], 0 = not a socket bus / untouched
        self.echo_filtered = False  # own VALVE_CMD echoes dropped in the kernel (udp_multicast)
        vmsg = codec.db.get_message_by_frame_id(codec.frame_id("valve"))
        self._valve_key = (vmsg.frame_id, bool(vmsg.is_extended_frame))
        self._modulo = {k: codec.counter_modulo(k) for k in ("valve", *SENSOR_KINDS) if codec.has(k)}
        self.counters = CounterCheck(self._modulo)  # received streams' rolling counters: lost, repeats per kind
        self.rx = {k: 0 for k in SENSOR_KINDS}  # valid frames per kind
        self.counts = {
            "frames_received": 0, "valve_sent": 0, "send_errors": 0, "tx_bus_down": 0, "crc_errors": 0,
            "dlc_errors": 0, "range_errors": 0, "remote_frames": 0, "unknown_frames": 0, "error_frames": 0,
            "echo_frames": 0, "bus_errors": 0, "bus_off_events": 0, "controller_restarts": 0, "reopens": 0,
            "open_failures": 0, "silence_resets": 0, "states": 0, "state_no_pressure": 0, "sensor_timeouts": 0,
            "stamp_fallbacks": 0, "estimator_resets": 0, "states_unpaired": 0, "encoder_gaps": 0, "driver_watchdog": 0,
            "driver_faults": 0, "driver_bus_off_reports": 0,
        }
        self.x1: float | None = None
        self.x3: float | None = None
        self._t_enc = -math.inf  # monotonic receive time of the last encoder / pressures frame
        self._t_prs = -math.inf
        self._t_rx = clock()  # last valid frame of any kind
        self.supply: dict[str, float] = {}
        self.driver: dict[str, Any] = {}
        self.last_applied = 0.0
        self.last_status = GuardStatus.NO_COMMAND
        self.tx_stats = LoopStats(self.period)
        self._tx_counter = 0
        self._send_err_run = 0
        self._enable = True
        self._disable_pulse = 0  # frames to send with enable 0 (clears a latched driver fault)
        self._reset_reason = ""  # set by any thread; the rx side closes and reopens the bus
        self._reopen_at = -math.inf
        self._backoff = self.cfg.reopen_backoff
        self._last_state_poll = -math.inf
        self.sensor_stale = True
        self._pending: tuple[int, float, float] | None = None  # (stamp_ns, x1, x2) waiting for its pressures
        self._t_pending = math.inf  # monotonic arrival of the pending sample's encoder frame
        self.t_sample = -math.inf  # monotonic arrival time of the last ENCODER frame
        self.n_samples = 0
        self.encoder_gap_max = 0.0  # longest arrival interval counted in encoder_gaps [s]
        self.phase_error_us = math.nan  # running mean |TX phase error| vs tx_offset after the encoder frame [us]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.missed_deadlines = 0
        self.io_error = ""  # why the I/O thread stopped ("" = running or stopped on request)
        self.before_tx: Callable[[float], None] | None = None  # hook run right before each VALVE_CMD

    # ----- bus lifecycle ----------------------------------------------------------------------
    def open(self) -> bool:
        """Open the bus now; on failure count it and schedule a retry. True if open."""
        try:
            self.bus = self.open_bus()
        except (can.CanError, OSError, ValueError) as exc:
            self.counts["open_failures"] += 1
            self._schedule_reopen(f"cannot open the bus: {exc}")
            return False
        self.rx_buffer = set_rx_buffer(self.bus, self.cfg.rx_buffer_bytes)
        # udp_multicast hands every sender its own frames back: dropped in the kernel (udp_filter)
        self.echo_filtered = drop_own_frames(self.bus, [self._valve_key[0]])
        self._t_rx = self.clock()
        self.counters.reset()  # counters restart their meaning after an outage
        return True

    def request_reset(self, reason: str) -> None:
        """Ask for the bus to be closed and reopened (thread safe; done by `poll`/the rx thread)."""
        if not self._reset_reason:
            self._reset_reason = reason

    def _schedule_reopen(self, reason: str) -> None:
        self._reopen_at = self.clock() + self._backoff
        self.log("warn", f"CAN: {reason}; reopening in {self._backoff:.2f} s")
        self._backoff = min(2.0 * self._backoff, self.cfg.reopen_backoff_max)

    def _close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError, ValueError):
                pass

    def _service_bus(self, now: float) -> bool:
        """Do a pending reset, reopen when due; True if the bus is open."""
        if self._reset_reason:
            reason, self._reset_reason = self._reset_reason, ""
            self._close()
            self._schedule_reopen(reason)
        if self.bus is None and now >= self._reopen_at:
            if self.open():
                self.counts["reopens"] += 1
                self.log("info", "CAN: bus reopened")
        return self.bus is not None

    # ----- receive ----------------------------------------------------------------------------
    def poll(self, timeout: float = 0.0, max_frames: int = 1000, flush: bool = True) -> int:
        """Handle queued frames (waiting up to `timeout` for the first), emit their states, supervise.

        `flush`: a sample still waiting for its pressures is emitted now with the latest ones (else only
        once `pair_timeout` has passed). Returns the number of frames handled.
        """
        n = 0
        now = self.clock()
        if self._service_bus(now):
            bus = self.bus
            t = timeout
            while n < max_frames:
                try:
                    msg = bus.recv(timeout=t)  # type: ignore[union-attr]  # None: closed meanwhile, handled
                except (can.CanError, OSError, ValueError, AttributeError) as exc:  # Attribute: closed meanwhile
                    self.counts["bus_errors"] += 1
                    self.request_reset(f"receive error: {exc}")
                    break
                if msg is None:
                    break
                self.handle_frame(msg, self.clock())
                n += 1
                t = 0.0
        if self._pending is not None and (flush or self.clock() - self._t_pending >= self.cfg.pair_timeout):
            self._flush_state()
        self.supervise(self.clock())
        if self._reset_reason:
            self._service_bus(self.clock())
        return n

    def handle_frame(self, msg: can.Message, now: float) -> None:
        """Decode and account one received frame; ENCODER frames produce a state sample."""
        self.counts["frames_received"] += 1
        if (msg.arbitration_id, msg.is_extended_id) == self._valve_key and not msg.is_error_frame:
            self.counts["echo_frames"] += 1  # our own frame echoed (udp_multicast), or a second master
            return
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        try:
            decoded = self.codec.decode(msg)
        except FrameError as exc:
            self.counts[MALFORMED_COUNTER[exc.kind]] += 1
            return
        if decoded is None:
            self.counts["unknown_frames"] += 1
            return
        kind, f = decoded
        self._t_rx = now
        self._backoff = self.cfg.reopen_backoff
        self.rx[kind] += 1
        lost = 0 if f["counter"] is None else self.counters.update(kind, f["counter"])
        if kind == "encoder":
            self._encoder(msg, f, lost, now)
        elif kind == "pressures":
            self.x3, self._t_prs = f["x3"], now
            if self._pending is not None:  # the pressures of the pending encoder sample
                self._flush_state(paired=True)
        elif kind == "status":
            self._status(f)
        else:
            self.supply = {"ps": f["ps"], "oil_temp": f.get("oil_temp", math.nan)}

    def _error_frame(self, msg: can.Message) -> None:
        self.counts["error_frames"] += 1
        if msg.arbitration_id & CAN_ERR_RESTARTED:
            self.counts["controller_restarts"] += 1
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self.counts["bus_off_events"] += 1
            self.request_reset("bus-off (error frame)")

    def _encoder(self, msg: can.Message, f: dict[str, Any], lost: int, now: float) -> None:
        x1 = f["x1"]
        if now - self._t_enc > self.cfg.sensor_timeout and self.estimator.x is not None:
            self.estimator.reset()
            self.sample_clock.reset()
            self.counts["estimator_resets"] += 1
        x2 = self.estimator.update(x1, 1 + lost)
        if self.cfg.velocity_source == "encoder":
            x2 = f["x2"]
        self.x1, self._t_enc = x1, now
        wall = self.wall()
        ts = msg.timestamp
        if not abs(ts - wall) <= self.cfg.stamp_max_skew:
            self.counts["stamp_fallbacks"] += 1
            ts = wall
        t_prev, self.t_sample = self.t_sample, now - (wall - ts)  # the frame's arrival on the monotonic clock
        self.n_samples += 1
        gap = self.t_sample - t_prev
        if GAP_PERIODS * self.cfg.encoder_period < gap <= self.cfg.sensor_timeout:  # late, not an outage
            self.counts["encoder_gaps"] += 1
            self.encoder_gap_max = max(self.encoder_gap_max, gap)
        if self.cfg.sample_clock:  # the sample instant: the arrival less its recovered delay (sample_clock.py)
            ts -= self.t_sample - self.sample_clock.update(self.t_sample, 1 + lost)
        if self._pending is not None:  # a bunch: the previous sample's pressures did not come in between
            self._flush_state()
        self._pending, self._t_pending = (round(ts * 1e9), x1, x2), now

    @property
    def pair_deadline(self) -> float:
        """Monotonic time by which the pending sample is emitted without its own pressures (inf: none)."""
        return self._t_pending + self.cfg.pair_timeout if self._pending is not None else math.inf

    def _flush_state(self, paired: bool = False) -> None:
        """Emit the pending encoder sample with the latest pressures (if they are fresh)."""
        p, self._pending, self._t_pending = self._pending, None, math.inf
        if p is None:
            return
        self.counts["states_unpaired"] += not paired
        if self.x3 is None or self.clock() - self._t_prs > self.cfg.sensor_timeout:
            self.counts["state_no_pressure"] += 1
            return
        self.counts["states"] += 1
        self.on_state(StateSample(p[0], p[1], p[2], self.x3))

    def _status(self, f: dict[str, Any]) -> None:
        bits = int(f.get("status_bits", 0))
        prev = int(self.driver.get("status_bits", 0))
        rising = bits & ~prev
        self.counts["driver_watchdog"] += bool(rising & DriverStatus.WATCHDOG)
        self.counts["driver_faults"] += bool(rising & DriverStatus.FAULT)
        boc = f.get("bus_off_count")
        if boc is not None and "bus_off_count" in self.driver and boc != self.driver["bus_off_count"]:
            self.counts["driver_bus_off_reports"] += 1
        self.driver = f

    def supervise(self, now: float) -> None:
        """Sensor timeout, silent bus and bus-state checks (called after each poll)."""
        stale = now - self._t_enc > self.cfg.sensor_timeout
        if stale and not self.sensor_stale:
            self.counts["sensor_timeouts"] += 1
            self.log("warn", f"CAN: no encoder frame for {self.cfg.sensor_timeout * 1e3:.0f} ms")
        self.sensor_stale = stale
        bus = self.bus
        if bus is None:
            return
        if self.cfg.silence_timeout > 0.0 and now - self._t_rx > self.cfg.silence_timeout:
            self.counts["silence_resets"] += 1
            self._t_rx = now
            self.request_reset(f"no frame for {self.cfg.silence_timeout:.1f} s")
        if now - self._last_state_poll >= BUS_STATE_POLL_S:
            self._last_state_poll = now
            if getattr(bus, "state", can.BusState.ACTIVE) == can.BusState.ERROR:
                self.counts["bus_off_events"] += 1
                self.request_reset("bus state ERROR (bus-off)")

    # ----- transmit ---------------------------------------------------------------------------
    def clear_fault(self) -> None:
        """Clear the guard's latched fault and pulse enable 0 -> 1 (clears a latched driver fault)."""
        self.guard.clear_fault()
        self._disable_pulse = 1

    def tx_step(self, now: float) -> None:
        """One control period: guarded current -> VALVE_CMD; publish the applied current."""
        t0 = time.perf_counter()
        x1 = self.x1 if now - self._t_enc <= self.cfg.sensor_timeout else None  # stale position: unknown
        u, status = self.guard.applied(now, x1)
        enable = self._enable and not status & GuardStatus.FAULT and not self._disable_pulse
        if not enable:
            u = 0.0
        self._send(u, enable)
        self.last_applied, self.last_status = u, status
        self.on_applied(u, status)
        self.tx_stats.tick(now, time.perf_counter() - t0)

    def _send(self, u: float, enable: bool) -> bool:
        bus = self.bus
        if bus is None:
            self.counts["tx_bus_down"] += 1
            return False
        msg = self.codec.encode_valve(u, self._tx_counter, enable)
        try:
            bus.send(msg, timeout=self.cfg.send_timeout)
        except (can.CanError, OSError, ValueError) as exc:
            self.counts["send_errors"] += 1
            self._send_err_run += 1
            if self._send_err_run >= self.cfg.send_error_limit:
                self._send_err_run = 0
                self.counts["bus_off_events"] += 1
                self.request_reset(f"{self.cfg.send_error_limit} send errors in a row (bus-off?): {exc}")
            return False
        self._send_err_run = 0
        self._tx_counter = next_counter(self._tx_counter, self._modulo["valve"])
        self.counts["valve_sent"] += 1
        if self._disable_pulse:
            self._disable_pulse -= 1
        return True

    # ----- thread -----------------------------------------------------------------------------
    def start(self) -> None:
        """Open the bus and start the I/O thread (receive, and VALVE_CMD at rate_hz on deadlines)."""
        self.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_thread, name="can_io", daemon=True)
        self._thread.start()

    def _run_thread(self) -> None:
        """`run_loop` as the I/O thread: an exception in it (a callback's) stops the I/O, sends the valve
        to neutral and is reported (`io_error`), never lost with the thread."""
        try:
            self.run_loop()
        except Exception as exc:  # noqa: BLE001 - any failure of the loop must reach the operator
            self.io_error = f"CAN I/O thread stopped: {type(exc).__name__}: {exc}"
            self.stop()
            self.log("error", f"{self.io_error}; valve sent to neutral")

    def end_thread(self) -> None:
        """End the I/O thread after its current iteration, bus left open: the caller drives the bridge on
        (`run_answering`)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._thread = None
        self._stop.clear()

    def request_stop(self) -> None:
        """Make `run_loop` return after the current iteration (thread safe)."""
        self._stop.set()

    def run_loop(self) -> None:
        """The I/O loop in the calling thread until `request_stop()` (the bus should be open)."""
        period = self.period
        t0 = self.clock()
        k = 1
        deadline = t0 + period
        while not self._stop.is_set():
            now = self.clock()
            if now >= deadline:
                if self.before_tx is not None:
                    self.before_tx(now)
                self.tx_step(now)
                self.supervise(now)
                k += 1
                deadline = t0 + k * period
                late = self.clock() - deadline
                if late > 0.0:  # overran one or more deadlines: skip them, do not bunch up
                    skip = int(late / period) + 1
                    self.missed_deadlines += skip
                    k += skip
                    deadline = t0 + k * period
                continue
            if self.bus is None and not self._reset_reason and now < self._reopen_at:
                self._stop.wait(min(deadline - now, IDLE_S))
                continue
            n = self.n_samples
            self.poll(timeout=max(0.0, min(deadline, self.pair_deadline) - now), max_frames=RX_BATCH, flush=False)
            if self.cfg.tx_phase_lock and self.n_samples != n:
                e = phase_error(self.t_sample + self.cfg.tx_offset, deadline, period)
                err_us = 1e6 * abs(e)
                self.phase_error_us = err_us if math.isnan(self.phase_error_us) else (
                    self.phase_error_us + PHASE_AVG * (err_us - self.phase_error_us))
                shift = self.cfg.tx_phase_gain * e
                t0 += shift
                deadline += shift

    def run_answering(self, answer: Callable[[], None], serve: Callable[[], None],
                      running: Callable[[], bool]) -> None:
        """The I/O loop with the answer inside it, in the calling thread (the composed chain's, no I/O thread).

        Each state is emitted (`on_state`), answered by `answer()` (which commands the guard) and its
        VALVE_CMD sent before the next frame is read. With `tx_phase_lock` the VALVE_CMD goes out `tx_offset`
        after the ENCODER frame's arrival (a constant command delay, as the deadline loop's) and `serve()`
        runs in the wait before it (one more wake-up per period, the VALVE_CMD's); without, it goes out at
        once and `serve()` after it (one wake-up per period, the frame's). A period with no state (a late or
        lost sample) still sends the guard's current (its last command, 0 mA once its watchdog ran out)
        `GAP_PERIODS` periods after the previous VALVE_CMD, and then every period; each such period counts
        in `missed_deadlines`. `running()` is asked every iteration.
        """
        period, gap = self.period, GAP_PERIODS * self.period
        locked, offset = self.cfg.tx_phase_lock, self.cfg.tx_offset
        deadline = self.clock() + gap
        while running():
            now = self.clock()
            if now >= deadline:  # no state for GAP_PERIODS: the guard's current, answered on what the chain has
                answer()
                self.tx_step(now)
                deadline = self.clock() + period
                self.missed_deadlines += 1
                serve()
                continue
            if self.bus is None and not self._reset_reason and now < self._reopen_at:
                self.sleep(min(deadline - now, IDLE_S))
                continue
            n = self.counts["states"]
            self.poll(timeout=max(0.0, min(deadline, self.pair_deadline) - now), max_frames=1, flush=False)
            if self.counts["states"] == n:
                continue
            answer()
            if locked:
                serve()
                wait = self.t_sample + offset - self.clock()
                if wait > 0.0:
                    self.sleep(wait)
            now = self.clock()
            self.tx_step(now)
            deadline = now + gap
            if not locked:
                serve()

    def stop(self) -> None:
        """Stop the I/O thread, send the valve to neutral (0 mA, enable 0), close the bus."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._enable = False
        for _ in range(self.cfg.neutral_frames):
            self._send(0.0, False)
        self._close()

    # ----- reporting --------------------------------------------------------------------------
    def snapshot(self, lifetime: bool = False) -> dict[str, Any]:
        """Counters, per-kind rx/lost, driver status and TX loop timing, flat, for diagnostics/summary.

        `lifetime` adds "loop": the TX loop's whole-run timing summary (for the end-of-run summary).
        """
        out: dict[str, Any] = dict(self.counts)
        for k in SENSOR_KINDS:
            out[f"rx_{k}"] = self.rx[k]
            out[f"lost_{k}"] = self.counters.lost.get(k, 0)
            out[f"repeat_{k}"] = self.counters.repeats.get(k, 0)
        out["bus_open"] = self.bus is not None
        out["rx_buffer_bytes"] = self.rx_buffer
        out["echo_filtered"] = self.echo_filtered
        out["sensor_stale"] = self.sensor_stale
        out["missed_deadlines"] = self.missed_deadlines
        out["tx_phase_error_us"] = self.phase_error_us
        out["sample_delay_us"] = 1e6 * self.sample_clock.mean_delay  # mean arrival - sample instant
        out["sample_clock_resyncs"] = self.sample_clock.resyncs
        out["encoder_gap_max_ms"] = 1e3 * self.encoder_gap_max
        out["applied_mA"] = self.last_applied
        out["guard_status"] = self.last_status.name or str(int(self.last_status))
        out["guard_fault"] = self.guard.fault
        out["io_error"] = self.io_error
        out.update({f"guard_{k}": v for k, v in self.guard.counts.items()})
        for k in ("applied_mA", "status_bits", "state", "cmd_age_ms", "bad_frames", "bus_off_count"):
            if k in self.driver:
                out[f"driver_{k}"] = self.driver[k]
        out.update({f"supply_{k}": v for k, v in self.supply.items()})
        out.update({f"tx_{k}": v for k, v in self.tx_stats.summary().items()})
        if lifetime:
            out["loop"] = self.tx_stats.summary(lifetime=True)
        return out
