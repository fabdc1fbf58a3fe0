"""Subscriptions that no executor serves: the node takes their messages when it chooses.

Why: on the 2-vCPU VMs this suite is measured on, every executor wake-up costs 30-90 us of CPU
(a timed futex wait and a cross-CPU wake-up per message; `./eha.sh bench` and docs/performance.md "Message and
wake-up cost"), and a 1 kHz graph moves about ten messages per period. A controller that takes its
inputs at its own deadline, or a recorder that drains its queues every few milliseconds, skips
those wake-ups; a lockstep controller waits for d_hat only (it comes after the state) and takes
the state with it, one wake-up per period instead of two.

A `Polled` subscription is built as rclpy's `Node.create_subscription` builds one (on rclpy's
implementation binding, with the node's handle) but is not registered with the node, so no
executor sees it; in the ROS graph it is a subscription of the node like any other (counts,
`ros2 topic info`, QoS matching). `take()` also returns DDS's message info: the source and
reception timestamps (system clock) and the publication sequence number.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type

Handler = Callable[[Any, dict], None]  # (message or CDR bytes, message info)


def topic_handler(handle: Callable[[str, Any, dict], None], topic: str) -> Handler:
    """A Handler that calls `handle(topic, msg, info)`: one callback serving several subscriptions."""
    return lambda msg, info: handle(topic, msg, info)


@dataclass
class Polled:
    """One subscription the owner takes from; `handler(msg, info)` gets what `take_all` takes."""

    topic: str
    msg_type: type
    raw: bool
    handler: Handler
    handle: Any  # rclpy's _rclpy.Subscription

    def take(self) -> tuple[Any, dict] | None:
        """The oldest queued message and its info, or None when the queue is empty."""
        return self.handle.take_message(self.msg_type, self.raw)

    def take_all(self) -> int:
        """Take and handle everything queued; the number taken."""
        n = 0
        while (r := self.handle.take_message(self.msg_type, self.raw)) is not None:
            self.handler(*r)
            n += 1
        return n

    def publisher_count(self) -> int:
        return self.handle.get_publisher_count()


class Waiter:
    """One reusable rcl wait set: block until one of some polled subscriptions (of any nodes of one
    context: chain_node waits across its members) has a message."""

    def __init__(self, context: Any, capacity: int) -> None:
        self.capacity = capacity
        self._ws = _rclpy.WaitSet(capacity, 0, 0, 0, 0, 0, context.handle)

    def wait(self, subs: Iterable[Polled], timeout_s: float) -> bool:
        """True when one of `subs` has a message, False once `timeout_s` passed without one."""
        ws = self._ws
        ws.clear_entities()
        for s in subs:
            ws.add_subscription(s.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        return bool(ws.get_ready_entities("subscription"))

    def destroy(self) -> None:
        self._ws.destroy_when_not_in_use()


class PolledInputs:
    """A node's polled subscriptions, with one reusable wait set to block until one has data."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.subs: list[Polled] = []
        self._waiter: Waiter | None = None

    def add(self, msg_type: type, topic: str, qos: QoSProfile, handler: Handler, raw: bool = False) -> Polled:
        check_is_valid_msg_type(msg_type)
        name = self.node.resolve_topic_name(topic)
        with self.node.handle:
            handle = _rclpy.Subscription(self.node.handle, msg_type, name, qos.get_c_qos_profile())
        sub = Polled(name, msg_type, raw, handler, handle)
        self.subs.append(sub)
        if self._waiter is not None:  # rebuilt for the new size on the next wait
            self._waiter.destroy()
            self._waiter = None
        return sub

    def take_all(self) -> int:
        """Take and handle everything queued, topic by topic."""
        return sum(s.take_all() for s in self.subs)

    def take_batch(self) -> list[tuple[Polled, Any, dict]]:
        """Everything queued on every subscription, merged in publication order (source timestamp)."""
        batch = []
        for s in self.subs:
            while (r := s.take()) is not None:
                batch.append((s, r[0], r[1]))
        batch.sort(key=lambda e: e[2]["source_timestamp"])
        return batch

    def wait(self, subs: Iterable[Polled], timeout_s: float) -> bool:
        """Block until one of `subs` has a message (True) or `timeout_s` passes (False)."""
        if self._waiter is None:
            self._waiter = Waiter(self.node.context, len(self.subs))
        return self._waiter.wait(subs, timeout_s)

    def destroy(self) -> None:
        """Before the node is destroyed (the subscriptions hold its handle)."""
        for s in self.subs:
            s.handle.destroy_when_not_in_use()
        self.subs.clear()
        if self._waiter is not None:
            self._waiter.destroy()
            self._waiter = None
