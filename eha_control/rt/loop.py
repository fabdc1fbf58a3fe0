"""Absolute-deadline periodic loop (ROS-free): serve other work, then sleep, then spin to the deadline.

Deadlines are t0 + k*period on the monotonic clock, so there is no drift. After an overrun the
loop skips the missed deadlines instead of bunching calls together, and counts them. The loop
runs in the thread that calls `run()`; between two steps it hands the remaining time to a
`serve(timeout)` callable (a node passes its executor's spin_once), so subscription callbacks and
the control step never run concurrently and never contend for the GIL. `align()` moves the
deadline grid, e.g. to a fixed delay after the plant's sample instants (phase lock).
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import math
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator

SPIN_MARGIN_S = 3.0e-5  # busy-wait the last 30 us before a deadline (measured: docs/performance.md, "Tried")
# A SCHED_FIFO thread that runs this long without blocking is broken (a loop blocks every period): Linux then
# sends SIGXCPU, which ends the process (RLIMIT_RTTIME, as RealtimeKit requires of real-time clients) [s]
RT_CPU_LIMIT_S = 5.0
PR_SET_TIMERSLACK = 29  # prctl option (linux/prctl.h)


def set_timer_slack(ns: int = 1) -> bool:
    """Linux timer slack of this thread (default 50 us) to `ns`: sleeps and timed waits end on time."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


# SCHED_FIFO, and a process a FIFO thread forks starts at normal scheduling (set_realtime_priority)
FIFO_POLICY = getattr(os, "SCHED_FIFO", 1) | getattr(os, "SCHED_RESET_ON_FORK", 0)


def set_realtime_priority(priority: int, cpu_limit_s: float = RT_CPU_LIMIT_S) -> str:
    """SCHED_FIFO at `priority` for every thread of this process (threads started later inherit it).

    All of them, not only the loop's: a 1 kHz node's messages pass through its DDS threads, which
    a FIFO loop thread would otherwise delay (measured: docs/performance.md, "Tried and not adopted").
    With SCHED_RESET_ON_FORK: a process these threads start (the controller's design worker) begins at
    normal scheduling, not as a FIFO peer of the chain (its start-up imported for a second at FIFO 10:
    86 ms loop stalls, and the recorder at FIFO 5 lost 3910 states). Threads still inherit FIFO.
    And RLIMIT_RTTIME: a thread that spins `cpu_limit_s` without blocking ends the process (SIGXCPU; the
    valve's watchdog then applies 0 mA) instead of holding a CPU from everything below it; a lower limit
    already set is kept. '' on success, else why not (needs CAP_SYS_NICE; not Linux).
    """
    if priority <= 0:
        return "disabled"
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_RTTIME)
        want = int(cpu_limit_s * 1e6)  # [us]
        infinite = resource.RLIM_INFINITY
        if soft == infinite or soft > want:
            new_hard = hard if hard != infinite and hard < want + 1_000_000 else want + 1_000_000
            resource.setrlimit(resource.RLIMIT_RTTIME, (min(want, new_hard), new_hard))
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), FIFO_POLICY, os.sched_param(priority))
        return ""
    except (OSError, AttributeError, ValueError, ImportError) as exc:
        return str(exc)


def background_process(nice: int, tid: int | None = None) -> str:
    """A thread (the calling one, or `tid`) to normal scheduling at `nice`, never a peer of the 1 kHz chain: the
    initializer of a worker process (the controller's design worker; 19 by default) or a background thread of a
    FIFO process (the composed recorder's bag writer; Linux schedules each thread on its own). Lives here, not in
    a node module, so that the spawned worker imports no rclpy before it runs. '' on success, else why not."""
    try:
        os.sched_setscheduler(0 if tid is None else tid, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id() if tid is None else tid, nice)
    except OSError as exc:
        return str(exc)
    return ""


def set_thread_realtime(tid: int, priority: int) -> str:
    """One thread of this process to SCHED_FIFO at `priority` (with SCHED_RESET_ON_FORK, as
    `set_realtime_priority`); '' on success, else why not."""
    try:
        os.sched_setscheduler(tid, FIFO_POLICY, os.sched_param(priority))
    except OSError as exc:
        return str(exc)
    return ""


def set_nice(nice: int) -> str:
    """Nice value of every thread of this process (Linux sets it per thread; new threads inherit it).

    '' on success, else why not (raising priority, nice < 0, needs CAP_SYS_NICE).
    """
    if nice == 0:
        return ""
    try:
        for tid in os.listdir("/proc/self/task"):
            os.setpriority(os.PRIO_PROCESS, int(tid), nice)
        return ""
    except (OSError, AttributeError) as exc:
        return str(exc)


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"  # Linux PM QoS: CPU wake-up latency bound, held while the file is open
_dma_fds: list[int] = []  # held requests: the kernel drops a request when its file closes (process exit)


def hold_cpu_dma_latency(us: int, path: str = CPU_DMA_LATENCY) -> str:
    """Ask Linux to keep every CPU's wake-up latency at most `us` microseconds until this process exits.

    With 0 the idle loop polls instead of halting: a thread woken by a timer, a socket or a futex
    starts at once, and on a virtual machine without the halt exit and re-entry (measured here: a
    sleep/wake cost 64 us of CPU and made the next 120 us of work 10-40 % slower; with 0 held, 22 us
    and none; docs/performance.md "Idle states"). The usual real-time setting (cyclictest holds it at 0 by
    default). The cost is power: idle CPUs spin. `us` < 0 leaves the system setting alone.
    '' on success (or us < 0), else why not (the file is root's by default).
    """
    if us < 0:
        return ""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        return f"{path}: {exc.strerror or exc}"
    try:
        os.write(fd, struct.pack("i", int(us)))  # a native s32
    except OSError as exc:
        os.close(fd)
        return f"{path}: {exc.strerror or exc}"
    _dma_fds.append(fd)
    return ""


def wait_until(deadline: float, spin_margin: float) -> None:
    """Sleep until spin_margin before `deadline`, then busy-wait to it."""
    remaining = deadline - time.monotonic()
    if remaining > spin_margin:
        time.sleep(remaining - spin_margin)
    while time.monotonic() < deadline:
        pass


@contextlib.contextmanager
def no_gc() -> Iterator[None]:
    """The cyclic garbage collector off for a realtime loop: its pauses grow with the heap and land at random
    steps (a composed CAN chain stalled 9 ms in one, the valve's watchdog cut it to 0 mA); the loops allocate
    no reference cycles. Collects and freezes the start-up heap first; collection is back on at exit."""
    gc.collect()
    gc.freeze()  # everything built at start-up is never scanned again
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.unfreeze()


class DeadlineLoop:
    """Calls `step(now_monotonic)` every `period` seconds at absolute deadlines."""

    def __init__(self, period: float, step: Callable[[float], None], spin_margin: float = SPIN_MARGIN_S) -> None:
        self.period = period
        self.step = step
        self.spin_margin = spin_margin
        self.missed = 0  # deadlines skipped after overruns
        self.realigned = 0  # align() calls that moved the grid
        self.t0 = math.nan  # deadline k is t0 + k*period [s, monotonic]
        self.k = 0
        self._far = 0  # consecutive align() errors above `snap`

    # --- deadline grid ------------------------------------------------------------------------
    def next_deadline(self) -> float:
        return self.t0 + self.k * self.period

    def align(self, t: float, gain: float = 1.0, snap: float = math.inf, persist: int = 1) -> float:
        """Move the grid towards having a deadline at `t` (mod period); returns the phase error [s].

        `gain` < 1 filters jittery phase measurements (a first-order phase-locked loop). An error
        larger than `snap` for `persist` calls in a row (the reference grid really moved, e.g. a
        restarted plant, not one late sample) is corrected at once. The next deadline never moves
        into the past, so aligning never costs a step.
        """
        if math.isnan(self.t0):
            return 0.0
        now = time.monotonic()
        k = self.k if self.next_deadline() > now else self.k + 1  # called from a step: the one after it
        err = math.remainder(self.t0 + k * self.period - t, self.period)
        self._far = self._far + 1 if abs(err) > snap else 0
        g = gain
        if self._far >= persist:
            g, self._far = 1.0, 0
            self.realigned += 1
        new_t0 = self.t0 - g * err
        if new_t0 + k * self.period > now:
            self.t0 = new_t0
        return err

    def _advance(self) -> None:
        self.k += 1
        late = time.monotonic() - self.next_deadline()
        if late > 0.0:  # overran one or more deadlines: skip them, do not bunch up
            skip = int(late / self.period) + 1
            self.missed += skip
            self.k += skip

    # --- running ------------------------------------------------------------------------------
    def run(self, serve: Callable[[float], None] | None = None, ok: Callable[[], bool] = lambda: True) -> None:
        """Loop in this thread while ok(); `serve(timeout)` does other work between steps.

        The cyclic garbage collector is off while the loop runs (`no_gc`).
        """
        with no_gc():
            self._loop(serve, ok)

    def _loop(self, serve: Callable[[float], None] | None, ok: Callable[[], bool]) -> None:
        self.t0, self.k = time.monotonic(), 1
        while ok():
            deadline = self.next_deadline()
            if serve is not None:
                while True:
                    remaining = deadline - self.spin_margin - time.monotonic()
                    if remaining <= 0.0:
                        break
                    serve(remaining)
                    deadline = self.next_deadline()  # serve() may have re-aligned the grid
            wait_until(deadline, self.spin_margin)
            self.step(time.monotonic())
            self._advance()
