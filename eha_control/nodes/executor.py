"""Who serves a node's callbacks: the executor, and the loop of a node that polls its inputs."""
from __future__ import annotations

import time
from collections.abc import Callable

SPIN_POLL_S = 0.1  # spin_once timeout of event-driven nodes; bounds the reaction to a stop signal [s]
SERVICE_PERIOD_S = 0.02  # nodes that poll their inputs serve timers and parameter services this often [s]


def make_executor():
    """rclpy's C++ EventsExecutor (far less per-callback overhead at 1 kHz); the default one otherwise."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()


def poll_loop(poll: Callable[[], None], serve: Callable[[float], None], running: Callable[[], bool]) -> None:
    """A node with polled inputs: `poll()` (waits for and takes them, at most SERVICE_PERIOD_S at a
    time) while running(), and `serve(0.0)` (timers, services) every SERVICE_PERIOD_S in between."""
    last = time.monotonic()
    while running():
        poll()
        if time.monotonic() - last >= SERVICE_PERIOD_S:
            serve(0.0)
            last = time.monotonic()
