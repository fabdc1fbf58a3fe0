"""The CAN bridge's I/O, in this process or in a child process of its own (ROS-free).

`can_bridge_node` talks to either class through the same small API: `start()`, `command(u, now)`,
`configure(limits)`, `clear_fault()`, `snapshot()`, `stop()`; samples and applied currents come
back through the `on_state` / `on_applied` callbacks.

- `InProcessIo`: `CanBridge` on a thread of the node's process (needed for python-can's in-process
  `virtual` bus, i.e. tests).
- `ChildProcessIo` (default): `CanBridge` in a spawned child process, so the 1 kHz VALVE_CMD
  deadlines, the watchdog and the receive path never wait for the node's GIL, which rclpy holds
  while it publishes (measured ~0.15-0.3 ms per message with three subscribers; in one process the
  TX loop fell to ~620 Hz in the full graph). Commands go down and samples come up a pipe as small
  binary records; the child reads pending commands right before each VALVE_CMD. Both processes use
  the same monotonic clock (Linux CLOCK_MONOTONIC is system wide).
"""
from __future__ import annotations

import gc
import json
import math
import multiprocessing as mp
import select
import signal
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import can

from eha_control.canbus.bridge import BridgeConfig, CanBridge, StateSample
from eha_control.canbus.codec import RigCodec
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_control.rt.loop import set_realtime_priority

SNAPSHOT_PERIOD_S = 1.0  # child -> node counters for /diagnostics
STOP_TIMEOUT_S = 5.0
READ_BATCH = 64  # records taken at once by the node's reader thread
_STATE = struct.Struct("<qddd")  # stamp_ns, x1, x2, x3
_APPLIED = struct.Struct("<dI")  # u [mA], GuardStatus bits
_CMD = struct.Struct("<dd")  # u [mA], monotonic time [s]
_LIMITS = struct.Struct("<dddd")  # GuardLimits fields in order
# record tags
T_STATE, T_APPLIED, T_LOG, T_SNAP, T_FINAL = b"S", b"A", b"L", b"N", b"F"
T_CMD, T_LIMITS, T_CLEAR, T_QUIT = b"U", b"G", b"C", b"Q"

Log = Callable[[str, str], None]


def _noop(*_: Any) -> None:
    return None


class InProcessIo:
    """`CanBridge` + `ValveGuard` on a thread of this process."""

    def __init__(self, bus_kwargs: dict[str, Any], codec: RigCodec, limits: GuardLimits, cfg: BridgeConfig,
                 on_state: Callable[[StateSample], None] = _noop,
                 on_applied: Callable[[float, GuardStatus], None] = _noop, log: Log = _noop) -> None:
        self.guard = ValveGuard(limits)
        self.bridge = CanBridge(lambda: can.Bus(**bus_kwargs), codec, self.guard, cfg, on_state=on_state,
                                on_applied=on_applied, log=log)

    def start(self) -> None:
        self.bridge.start()

    def command(self, u: float, now: float) -> bool:
        return self.guard.command(u, now)

    def configure(self, limits: GuardLimits) -> None:
        self.guard.configure(limits)

    def clear_fault(self) -> None:
        self.bridge.clear_fault()

    def snapshot(self) -> dict[str, Any]:
        return self.bridge.snapshot()

    def stop(self) -> dict[str, Any]:
        self.bridge.stop()
        return self.bridge.snapshot(lifetime=True)


def _readable(conn: Any) -> Callable[[], bool]:
    """A cheap `conn.poll(0)`: one poll(2) on a poll object made once (Connection.poll builds a
    selector per call, ~15 us of Python at 1 kHz or more)."""
    p = select.poll()
    p.register(conn.fileno(), select.POLLIN)
    return lambda: bool(p.poll(0))


def _child_main(conn: Any, bus_kwargs: dict[str, Any], dbc: str | None, names: dict[str, str | None],
                limits: tuple[float, ...], cfg: dict[str, Any], rt_priority: int) -> None:
    """Child process: run the bridge loop in this (main) thread until told to quit or the node is gone.

    SIGINT/SIGTERM are ignored: the node stops the child (Ctrl-C reaches the whole process group),
    and if the node dies the pipe ends, which also stops the loop; either way the valve goes to
    neutral before the bus is closed.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)

    running: list[CanBridge] = []

    def send(rec: bytes) -> None:
        try:
            conn.send_bytes(rec)
        except (OSError, ValueError):  # the node is gone
            for b in running:
                b.request_stop()

    def on_state(s: StateSample) -> None:
        send(T_STATE + _STATE.pack(*s))

    def on_applied(u: float, status: GuardStatus) -> None:
        send(T_APPLIED + _APPLIED.pack(u, int(status)))

    def log(level: str, text: str) -> None:
        send(T_LOG + json.dumps([level, text]).encode())

    if rt_priority > 0:
        why = set_realtime_priority(rt_priority)
        if why:
            log("warn", f"rt_priority {rt_priority} not applied: {why}")
    guard = ValveGuard(GuardLimits(*limits))
    bridge = CanBridge(lambda: can.Bus(**bus_kwargs), RigCodec(dbc, names), guard, BridgeConfig(**cfg),
                       on_state=on_state, on_applied=on_applied, log=log)
    running.append(bridge)
    last_snap = [time.monotonic()]

    def before_tx(now: float) -> None:
        while True:
            try:
                if not readable():
                    break
                rec = conn.recv_bytes()
            except (EOFError, OSError):  # the node is gone: stop, valve to neutral
                bridge.request_stop()
                return
            tag, body = rec[:1], rec[1:]
            if tag == T_CMD:
                guard.command(*_CMD.unpack(body))
            elif tag == T_LIMITS:
                guard.configure(GuardLimits(*_LIMITS.unpack(body)))
            elif tag == T_CLEAR:
                bridge.clear_fault()
            elif tag == T_QUIT:
                bridge.request_stop()
        if now - last_snap[0] >= SNAPSHOT_PERIOD_S:
            last_snap[0] = now
            send(T_SNAP + json.dumps(bridge.snapshot(), default=float).encode())

    bridge.before_tx = before_tx
    readable = _readable(conn)
    gc.collect()
    gc.freeze()  # the start-up heap (DBC, codec) is never scanned again: collections stay short
    try:
        bridge.open()
        bridge.run_loop()
    finally:
        bridge.stop()
        final = {**bridge.snapshot(lifetime=True), "io_cpu_s": time.process_time()}
        send(T_FINAL + json.dumps(final, default=float).encode())
        conn.close()


class ChildProcessIo:
    """`CanBridge` + `ValveGuard` in a spawned child process; records over a pipe."""

    def __init__(self, bus_kwargs: dict[str, Any], dbc: str | None, names: dict[str, str | None],
                 limits: GuardLimits, cfg: BridgeConfig, rt_priority: int = 0,
                 on_state: Callable[[StateSample], None] = _noop,
                 on_applied: Callable[[float, GuardStatus], None] = _noop, log: Log = _noop) -> None:
        self.on_state, self.on_applied, self.log = on_state, on_applied, log
        ctx = mp.get_context("spawn")  # never fork a process with DDS threads
        self._conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_child_main, name="can_io", daemon=True,
                                args=(child, bus_kwargs, dbc, names, tuple(asdict(limits).values()), asdict(cfg),
                                      rt_priority))
        self._snap: dict[str, Any] = {}
        self._final: dict[str, Any] | None = None
        self._reader = threading.Thread(target=self._read, name="can_io_reader", daemon=True)
        self._send_lock = threading.Lock()
        self.rejected = 0
        self.superseded = 0  # states / applied currents not published: a newer one was already queued

    def start(self) -> None:
        self.proc.start()
        self._reader.start()

    def _send(self, rec: bytes) -> None:
        with self._send_lock:
            try:
                self._conn.send_bytes(rec)
            except (OSError, ValueError):  # child gone: the node's diagnostics report it
                pass

    def command(self, u: float, now: float) -> bool:
        u = float(u)
        if not math.isfinite(u):
            self.rejected += 1
            return False
        self._send(T_CMD + _CMD.pack(u, now))
        return True

    def configure(self, limits: GuardLimits) -> None:
        self._send(T_LIMITS + _LIMITS.pack(*asdict(limits).values()))

    def clear_fault(self) -> None:
        self._send(T_CLEAR)

    def _read(self) -> None:
        """Forward records; of the states / applied currents queued at once only the newest is published
        (a node that fell behind catches up instead of publishing a backlog of stale samples)."""
        closed = False
        readable = _readable(self._conn)
        while not closed:
            try:
                recs = [self._conn.recv_bytes()]
            except (EOFError, OSError):
                return
            try:
                while len(recs) < READ_BATCH and readable():
                    recs.append(self._conn.recv_bytes())
            except (EOFError, OSError):  # the child closed its end: handle what came before
                closed = True
            state = applied = None
            for rec in recs:
                tag = rec[:1]
                if tag == T_STATE:
                    self.superseded += state is not None
                    state = rec
                elif tag == T_APPLIED:
                    self.superseded += applied is not None
                    applied = rec
                elif self._other(tag, rec[1:]):
                    return
            if state is not None:
                self.on_state(StateSample(*_STATE.unpack(state[1:])))
            if applied is not None:
                u, bits = _APPLIED.unpack(applied[1:])
                self.on_applied(u, GuardStatus(bits))

    def _other(self, tag: bytes, body: bytes) -> bool:
        """Snapshot, final snapshot (True: the child is done) and log records."""
        if tag == T_SNAP:
            self._snap = json.loads(body)
        elif tag == T_FINAL:
            self._final = json.loads(body)
            return True
        elif tag == T_LOG:
            level, text = json.loads(body)
            self.log(level, text)
        return False

    @property
    def got_final(self) -> bool:
        """Whether the child's final counters arrived (after `stop`)."""
        return self._final is not None

    def snapshot(self) -> dict[str, Any]:
        snap = dict(self._snap)
        snap["io_process_alive"] = self.proc.is_alive()
        snap["guard_rejected"] = snap.get("guard_rejected", 0) + self.rejected
        snap["node_superseded"] = self.superseded
        return snap

    def stop(self) -> dict[str, Any]:
        """Quit the child (it sends the valve to neutral and closes the bus); its final counters."""
        if self.proc.is_alive():
            self._send(T_QUIT)
        self._reader.join(timeout=STOP_TIMEOUT_S)
        self.proc.join(timeout=STOP_TIMEOUT_S)
        if self.proc.is_alive():
            self.log("error", "CAN I/O process did not stop; terminating it")
            self.proc.terminate()
            self.proc.join(timeout=STOP_TIMEOUT_S)
        if self._final is None:
            return {**self.snapshot(), "loop": {}}
        self._snap = self._final
        return {**self.snapshot(), "loop": self._final.get("loop", {})}
