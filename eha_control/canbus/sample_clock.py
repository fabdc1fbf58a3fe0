"""Sample times of a periodic sensor from the arrival times of its frames (ROS-free).

A sensor frame (ENCODER) is sampled on the sensor's own clock, every `period`, and arrives some time
later: after the bus's arbitration, the sender's and the receiver's scheduling. That delay only ever
adds (a frame never arrives before it was sampled), and on a loaded machine or behind a late sender it
comes in bursts: one frame 2 ms late, the next ones bunched right after it. Stamping a sample with its
arrival puts that jitter into the sample time: the controller then evaluates the reference at the wrong
instant, by the delay, so a 1.5 ms late frame on a 0.04 m/s stroke reads as a 60 um tracking error that
the plant never had (measured over CAN with the rig emulator: the position advanced by one period while
the stamp advanced by 2.6).

`SampleClock` recovers the sample instants as the lower envelope of the arrivals on the nominal grid.
Frame n (counted in periods: a lost frame still counts, `steps` = 1 + frames lost) arrived at a_n; each
arrival bounds the grid's offset from above, c <= a_j - j * period, so

    t_n = n * period + min over the last `window` frames j of (a_j - j * period).

A late frame raises only its own bound, so it keeps its sample's time; a frame earlier than the grid
lowers it at once. The window (a sliding minimum, O(1) per frame) lets the grid follow a sender whose
clock is off nominal: a sender slower by a fraction r makes the stamps lag by at most
r * window * period (100 ppm, 100 frames of 1 ms: 10 us); a faster one by none. A frame more than
`resync` behind the grid (an outage longer than the frame counter's wrap, a clock step) starts it again.
"""
from __future__ import annotations

import math
from collections import deque

__all__ = ["SampleClock"]


class SampleClock:
    """Sample time [s] of each frame of a periodic sender from its arrival time [s] (see module doc)."""

    def __init__(self, period: float, window: int, resync: float) -> None:
        if not period > 0.0 or not window >= 1 or not resync > 0.0:
            raise ValueError(f"SampleClock: period {period} > 0, window {window} >= 1, resync {resync} > 0")
        self.period = period  # nominal sample period of the sender [s]
        self.window = int(window)  # frames whose arrivals bound the grid [-]
        self.resync = resync  # a frame later than this behind the grid restarts it [s]
        self._n = -1  # period index of the last frame (-1: none yet)
        self._bounds: deque[tuple[int, float]] = deque()  # (n_j, a_j - n_j * period), keys increasing
        self.resyncs = 0  # restarts after the first frame (outages, counter wraps, clock steps)
        self.delay_sum = 0.0  # sum of (arrival - sample time) [s]
        self.frames = 0

    def reset(self) -> None:
        """Forget the grid: the next frame's arrival is its sample time (after a sensor timeout)."""
        self._n = -1
        self._bounds.clear()

    def update(self, arrival: float, steps: int = 1) -> float:
        """Sample time [s] of a frame that arrived at `arrival` [s], `steps` periods after the previous one."""
        b = self._bounds
        n = self._n + steps if self._n >= 0 else 0
        key = arrival - n * self.period
        if b and key - b[0][1] > self.resync:
            self.resyncs += 1
            b.clear()
            n, key = 0, arrival
        while b and b[-1][1] >= key:
            b.pop()
        b.append((n, key))
        while b[0][0] <= n - self.window:
            b.popleft()
        self._n = n
        t = n * self.period + b[0][1]
        self.frames += 1
        self.delay_sum += arrival - t
        return t

    @property
    def mean_delay(self) -> float:
        """Mean of arrival - sample time over the frames so far [s] (NaN before the first)."""
        return self.delay_sum / self.frames if self.frames else math.nan
