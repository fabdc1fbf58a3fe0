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

Records up the pipe: every state sample, in order, carries the applied currents of the VALVE_CMD
frames sent since the previous one (one write and one wake-up of the node per period, not two);
without states, applied currents go up on their own every `APPLIED_BATCH` frames. A reader thread
of the node takes them from the start; chain_node takes over (`take_over()`) once its loop runs and
then drains in its own thread (`drain()` when `fileno()` is readable): a state is read, published,
answered by the DOB and the controller, and its current written down, with no thread hand-over.
Nothing is dropped on the way: every state and every applied current reaches `on_state` / `on_applied`.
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
from eha_control.canbus.sockets import readable
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_control.rt.loop import set_realtime_priority

SNAPSHOT_PERIOD_S = 1.0  # child -> node counters for /diagnostics
STOP_TIMEOUT_S = 5.0
READ_BATCH = 64  # records taken at once by `drain`
APPLIED_BATCH = 8  # without states, applied currents go up the pipe this many at a time
READER_POLL_S = 0.05  # the reader thread looks this often whether the owner has taken over [s]
_STATE = struct.Struct("<qddd")  # stamp_ns, x1, x2, x3
_APPLIED = struct.Struct("<dI")  # u [mA], GuardStatus bits
_CMD = struct.Struct("<dd")  # u [mA], monotonic time [s]
_LIMITS = struct.Struct("<dddd")  # GuardLimits fields in order
# record tags: a state record is the state then the applied currents before it; an applied record only those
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


class InlineIo(InProcessIo):
    """`InProcessIo` whose thread runs until the composed chain takes the bridge over (`take_over`) and drives
    it from its own thread (`CanBridge.run_answering`): receive, answer and VALVE_CMD in one thread, no
    process or thread hand-over. The guard's watchdog then acts only while that thread runs: if it stalls, no
    VALVE_CMD goes out and the driver's own watchdog takes the valve to 0 mA."""

    def take_over(self) -> CanBridge:
        """Stop the I/O thread (its last iteration ends) and hand the bridge to the caller."""
        self.bridge.end_thread()
        return self.bridge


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
    applied: list[bytes] = []  # applied currents not yet sent up

    def send(rec: bytes) -> None:
        try:
            conn.send_bytes(rec)
        except (OSError, ValueError):  # the node is gone
            for b in running:
                b.request_stop()

    def on_state(s: StateSample) -> None:
        send(b"".join((T_STATE, _STATE.pack(*s), *applied)))
        applied.clear()

    def on_applied(u: float, status: GuardStatus) -> None:
        applied.append(_APPLIED.pack(u, int(status)))
        if len(applied) >= APPLIED_BATCH:
            flush_applied()

    def flush_applied() -> None:
        if applied:
            send(b"".join((T_APPLIED, *applied)))
            applied.clear()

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
                if not queued():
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
    queued = readable(conn)
    gc.collect()
    gc.freeze()  # the start-up heap (DBC, codec) is never scanned again: collections stay short
    try:
        bridge.open()
        bridge.run_loop()
    finally:
        bridge.stop()
        flush_applied()
        final = {**bridge.snapshot(lifetime=True), "io_cpu_s": time.process_time()}
        send(T_FINAL + json.dumps(final, default=float).encode())
        conn.close()


class ChildProcessIo:
    """`CanBridge` + `ValveGuard` in a spawned child process; records over a pipe, taken by a reader thread
    until the owner takes over (`take_over`) and calls `drain()` itself."""

    def __init__(self, bus_kwargs: dict[str, Any], dbc: str | None, names: dict[str, str | None],
                 limits: GuardLimits, cfg: BridgeConfig, rt_priority: int = 0,
                 on_state: Callable[[StateSample], None] = _noop,
                 on_applied: Callable[[float, GuardStatus], None] = _noop, log: Log = _noop) -> None:
        self.on_state, self.on_applied, self.log = on_state, on_applied, log
        ctx = mp.get_context("spawn")  # never fork a process with DDS threads
        self._conn, child = ctx.Pipe(duplex=True)
        self.child_conn = child  # closed here once the child has it: the child's death is then an EOF
        self.proc = ctx.Process(target=_child_main, name="can_io", daemon=True,
                                args=(child, bus_kwargs, dbc, names, tuple(asdict(limits).values()), asdict(cfg),
                                      rt_priority))
        self._snap: dict[str, Any] = {}
        self._final: dict[str, Any] | None = None
        self._closed = False  # the child's end of the pipe is closed (or its final counters came)
        self.stopping = False  # stop() was called: the child ends on request, not on its own
        # A reader thread drains from the start (a full pipe would block the child's 1 kHz loop); an owner that
        # drains in its own thread (chain_node) calls take_over() once its loop runs.
        self.owner_drains = False
        self._reader = threading.Thread(target=self._read, name="can_io_reader", daemon=True)
        self._drain_lock = threading.Lock()
        self._readable = readable(self._conn)
        self._send_lock = threading.Lock()
        self.rejected = 0
        self.records = {"states": 0, "applied": 0}  # taken from the pipe and handed on

    def start(self) -> None:
        self.proc.start()
        self.child_conn.close()
        self._reader.start()

    def take_over(self) -> None:
        """From now on the caller's `drain()` takes the records; the reader thread ends (within READER_POLL_S)."""
        self.owner_drains = True
        if self._reader.is_alive() and self._reader is not threading.current_thread():
            self._reader.join()

    def fileno(self) -> int:
        """The pipe's descriptor: readable when `drain` has something to take."""
        return self._conn.fileno()

    @property
    def closed(self) -> bool:
        """Whether the child is done (its final counters came, or its end of the pipe closed)."""
        return self._closed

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
        """The reader thread: every record, in order, until the child is done or the owner takes over."""
        while not self._closed and not self.owner_drains:
            try:
                ready = select.select([self._conn], [], [], READER_POLL_S)[0]
            except (OSError, ValueError):
                return
            if ready and not self.owner_drains:
                self.drain()

    def drain(self, max_records: int = READ_BATCH) -> int:
        """Hand on the records queued now (at most `max_records`), in order; the number taken."""
        with self._drain_lock:
            return self._drain(max_records)

    def _drain(self, max_records: int) -> int:
        n = 0
        while n < max_records and not self._closed:
            try:
                if not self._readable():
                    break
                rec = self._conn.recv_bytes()
            except (EOFError, OSError):  # the child closed its end
                self._closed = True
                break
            n += 1
            tag = rec[:1]
            if tag == T_STATE:
                self.records["states"] += 1
                self.on_state(StateSample(*_STATE.unpack_from(rec, 1)))
                self._applied(rec, 1 + _STATE.size)
            elif tag == T_APPLIED:
                self._applied(rec, 1)
            elif self._other(tag, rec[1:]):
                self._closed = True
        return n

    def _applied(self, rec: bytes, offset: int) -> None:
        for u, bits in _APPLIED.iter_unpack(memoryview(rec)[offset:]):
            self.records["applied"] += 1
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
        snap["node_states"] = self.records["states"]
        snap["node_applied"] = self.records["applied"]
        return snap

    def stop(self) -> dict[str, Any]:
        """Quit the child (it sends the valve to neutral and closes the bus); its final counters."""
        self.stopping = True
        if self.proc.is_alive():
            self._send(T_QUIT)
        if not self.owner_drains:
            self._reader.join(timeout=STOP_TIMEOUT_S)
        else:  # the owner's drain() is no longer called: take what is left here (the final counters among it)
            t_end = time.monotonic() + STOP_TIMEOUT_S
            while not self._closed and time.monotonic() < t_end:
                if select.select([self._conn], [], [], 0.05)[0]:
                    self.drain()
        self.proc.join(timeout=STOP_TIMEOUT_S)
        if self.proc.is_alive():
            self.log("error", "CAN I/O process did not stop; terminating it")
            self.proc.terminate()
            self.proc.join(timeout=STOP_TIMEOUT_S)
        if self._final is None:
            return {**self.snapshot(), "loop": {}}
        self._snap = self._final
        return {**self.snapshot(), "loop": self._final.get("loop", {})}
