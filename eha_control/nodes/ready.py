"""The start handshake: a node that answers others' samples waits until its writers and readers have matched,
then announces its role on /eha/ready; the plant's (or bridge's) start gate waits for every role."""
from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.node import Node
from std_msgs.msg import String

from eha_control.nodes.qos import READY_QOS
from eha_control.topics import TOPIC_READY

ANSWERING_ROLES = ("dob", "controller", "reference")  # the `ready_role`s a start gate waits for
READER_WAIT_POLL_S = 0.01  # start: how often a node checks that its data writers have matched their readers [s]


def announce_ready(node: Node) -> None:
    """Publish the node's `ready_role` (if it has one) on TOPIC_READY, latched: it answers from now on.

    The plant's gate cannot see this itself: a DOB whose d_hat writer took 2.4 s to match its readers
    (a slow spell) answered nothing meanwhile, and the realtime run commanded 0 mA for its first 2.4 s
    (RMS 1.4 mm over 2-10 s against 0.002-0.01 mm after; measured)."""
    role = getattr(node, "ready_role", "")
    if role:
        node.create_publisher(String, TOPIC_READY, READY_QOS).publish(String(data=role))  # the node keeps it


class ReadyRoles:
    """The roles announced on TOPIC_READY, for a start gate (subscribes on creation)."""

    def __init__(self, node: Node) -> None:
        self.roles: set[str] = set()
        node.create_subscription(String, TOPIC_READY, self._add, READY_QOS)

    def _add(self, msg: String) -> None:
        self.roles.add(msg.data)

    def complete(self) -> bool:
        return set(ANSWERING_ROLES) <= self.roles


def wait_for_readers(node: Node, n: int, running: Callable[[], bool]) -> bool:
    """Start gate of a node that answers others' samples (DOB, controller, reference): block, serving
    nothing, until each of its /eha data writers has matched `n` readers and (n > 0) each of its /eha
    and /clock readers has matched a writer; False if stopped first.

    A VOLATILE sample written before its writer has matched a reader never reaches that reader, and
    discovery matches a writer to a reader independently of the reverse: a lockstep bag missed the
    first 41 d_hat although the recorder's reader had already seen the DOB's writer (measured). The
    readers' side likewise: a reader drops what a writer it has not matched yet sends, until a
    heartbeat repairs it (a lockstep run's reference answered the first /clock more than 0.5 s late,
    and the plant resent its first sample)."""
    pubs = [p for p in node.publishers if p.topic_name.startswith("/eha/")]
    polled = getattr(node, "inputs", None)
    readers = [(s.topic_name, s.get_publisher_count) for s in node.subscriptions]
    readers += [(s.topic, s.publisher_count) for s in (polled.subs if polled is not None else ())]
    counts = [count for topic, count in readers if n > 0 and (topic.startswith("/eha/") or topic == "/clock")]
    while running():
        if all(p.get_subscription_count() >= n for p in pubs) and all(count() >= 1 for count in counts):
            return True
        time.sleep(READER_WAIT_POLL_S)
    return False


def pass_start_gate(node: Node, running: Callable[[], bool]) -> None:
    """wait_for_readers with the node's min_subscribers, then announce_ready (unless stopped first)."""
    if wait_for_readers(node, int(getattr(node, "p", {}).get("min_subscribers", 0)), running):
        announce_ready(node)
