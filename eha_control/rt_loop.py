"""Absolute-deadline periodic loop on a thread (ROS-free): sleep most of the wait, spin the rest.

Deadlines are t0 + k*period, so there is no drift; after an overrun the loop skips the missed
deadlines instead of bunching calls together, and counts them.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

SPIN_MARGIN_S = 0.0003  # busy-wait the last 0.3 ms before a deadline (tuned on measurement, see bench)


class DeadlineLoop:
    """Calls `step(now_monotonic)` every `period` seconds on its own thread."""

    def __init__(self, period: float, step: Callable[[float], None], spin_margin: float = SPIN_MARGIN_S) -> None:
        self.period = period
        self.step = step
        self.spin_margin = spin_margin
        self.missed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)

    def _run(self) -> None:
        next_t = time.monotonic() + self.period
        k = 1
        t0 = next_t - self.period
        while not self._stop.is_set():
            wait_until(next_t, self.spin_margin)
            now = time.monotonic()
            self.step(now)
            k += 1
            next_t = t0 + k * self.period
            late = time.monotonic() - next_t
            if late > 0.0:  # overran one or more deadlines: skip them, do not bunch up
                skip = int(late / self.period) + 1
                self.missed += skip
                k += skip
                next_t = t0 + k * self.period


def wait_until(deadline: float, spin_margin: float) -> None:
    """Sleep until spin_margin before `deadline`, then busy-wait to it."""
    remaining = deadline - time.monotonic()
    if remaining > spin_margin:
        time.sleep(remaining - spin_margin)
    while time.monotonic() < deadline:
        time.sleep(0)  # yields the GIL so subscription callbacks on other threads still run
