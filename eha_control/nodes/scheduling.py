"""A node process's scheduling: timer slack and SCHED_FIFO for realtime loops, nice and the CPU idle-state bound."""
from __future__ import annotations

from rclpy.node import Node

from eha_control.rt.loop import hold_cpu_dma_latency, set_nice, set_realtime_priority, set_timer_slack


def prepare_realtime(node: Node, priority: int) -> None:
    """For a node whose thread runs a realtime loop: 1 ns timer slack, SCHED_FIFO if asked (logged if refused)."""
    set_timer_slack()
    why = set_realtime_priority(priority)
    if why and why != "disabled":
        node.get_logger().warning(f"SCHED_FIFO not available ({why}); normal scheduling")


def process_settings(node: Node) -> None:
    """The node's `nice` and `cpu_dma_latency` for this process (each refusal logged)."""
    p = getattr(node, "p", {})
    nice = int(p.get("nice", 0))
    if nice:
        why = set_nice(nice)
        if why:
            node.get_logger().warning(f"nice {nice} not applied ({why})")
    dma = int(p.get("cpu_dma_latency", -1))
    why = hold_cpu_dma_latency(dma)
    if why:
        node.get_logger().warning(f"cpu_dma_latency {dma} us not held ({why}): idle CPUs halt, wake-ups cost more")
