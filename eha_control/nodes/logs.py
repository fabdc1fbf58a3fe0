"""Logging from realtime loops: one call site per level, rate-limited event lines, rclpy's caches warmed up."""
from __future__ import annotations

import inspect
import math
import time
from typing import Any

from rclpy.node import Node

EVENT_LOG_INTERVAL_S = 1.0  # fault transitions inside realtime loops: at most one log line per second [s]


def warm_up_logging() -> None:
    """Fill the caches rclpy's logger fills on its first call, before a realtime loop starts.

    rclpy identifies each log call site with inspect.getframeinfo, whose first call maps every
    loaded module to its file: measured 18 ms of CPU inside one 1 ms step (the first EventLog line
    of a run). The log calls of the loops all come through this module (EventLog).
    """
    frame = inspect.currentframe()
    if frame is not None:  # None only on a Python without stack frame support
        inspect.getframeinfo(frame)


def log_at(logger: Any, level: str, text: str) -> None:
    """Log `text` at `level` ("info", "warn"/"warning", "error"), each level from a call site of its own.

    rclpy keys a log call's context by its call site and raises ValueError ("Logger severity cannot be
    changed between calls") when one site logs at a second severity: `getattr(logger, level)(text)`
    killed a node at its first "resumed" line after a warning.
    """
    if level in ("warn", "warning"):
        logger.warning(text)
    elif level == "error":
        logger.error(text)
    else:
        logger.info(text)


class EventLog:
    """At most one log line per `min_interval` (rclpy logging costs ~100 us: too much inside a 1 kHz
    loop when a fault flaps); suppressed lines are counted and the count is given with the next one."""

    def __init__(self, node: Node, min_interval: float = EVENT_LOG_INTERVAL_S) -> None:
        self.logger = node.get_logger()
        self.min_interval = min_interval
        self.last = -math.inf
        self.suppressed = 0

    def __call__(self, level: str, text: str) -> None:
        now = time.monotonic()
        if now - self.last < self.min_interval:
            self.suppressed += 1
            return
        if self.suppressed:
            text += f" ({self.suppressed} similar events not logged)"
        log_at(self.logger, level, text)
        self.last, self.suppressed = now, 0
