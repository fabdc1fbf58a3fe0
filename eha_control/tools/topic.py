"""./eha.sh topic: list the running graph's topics, measure a topic's rate, print its messages (as `ros2 topic`).

`hz` takes the messages raw (no deserialization) and times them by their DDS reception timestamps, so
the figure is the rate at which they reached this process, not the rate at which it got to them.
"""
from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import time
from typing import Any

from eha_control.tools.remote import WAIT, ToolError, tool_node, wait_s, where

HZ_PRINT_S = 1.0  # hz prints a line this often [s]


def topic_type(node, topic: str) -> type:
    """The message class of a topic on the graph (waits up to wait_s() for discovery)."""
    import rclpy

    from eha_control.bag.mcap_io import message_class

    t_end = time.monotonic() + wait_s()
    while True:
        types = dict(node.get_topic_names_and_types())
        if topic in types:
            return message_class(types[topic][0])
        if time.monotonic() > t_end:
            raise ToolError(f"no topic {topic} on {where()} (topic list shows what there is)")
        rclpy.spin_once(node, timeout_sec=0.1)


OWN_TOPICS = {"/parameter_events", "/rosout"}  # every node has them, this tool's own included
SETTLED_S = 1.0  # topic list: the graph counts as discovered once its topics stay the same this long [s]


def nodes_discovered(node) -> bool:
    """Every node the graph names has its writers discovered: the node names come with a participant's
    discovery, its endpoints one by one after it, and every rclpy node writes /rosout (a busy machine's
    `topic list` once printed one reader of the recorder's and nothing else, after a second without change)."""
    for name, ns in node.get_node_names_and_namespaces():
        try:
            pubs = node.get_publisher_names_and_types_by_node(name, ns)
        except Exception:  # noqa: BLE001 - the node went meanwhile (NodeNameNonExistentError): not settled
            return False
        if not any(topic == "/rosout" for topic, _types in pubs):
            return False
    return True


def discovered_topics(node) -> list[tuple[str, list[str]]]:
    """The graph's topics once discovery has settled (or after wait_s()), sorted: unchanged for SETTLED_S,
    with the writers of every node discovered."""
    t_end = time.monotonic() + wait_s()
    last, since = None, time.monotonic()
    while time.monotonic() < t_end:
        now = sorted((n, list(t)) for n, t in node.get_topic_names_and_types())
        if now != last:
            last, since = now, time.monotonic()
        elif ({n for n, _ in now} - OWN_TOPICS and time.monotonic() - since >= SETTLED_S
              and nodes_discovered(node)):
            break
        time.sleep(0.1)
    return last or []


def qos_for(node, topic: str):
    """Reliable when every publisher is (the /eha topics), else best effort: never incompatible."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    pubs = node.get_publishers_info_by_topic(topic)
    reliable = pubs and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
    return QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)


def rate_line(stamps_ns: list[int]) -> str:
    """`average rate: ... min: ... max: ... std dev: ... window: N` over the reception times."""
    if len(stamps_ns) < 2:
        return "no messages yet" if not stamps_ns else "1 message so far"
    gaps = [(b - a) * 1e-9 for a, b in itertools.pairwise(stamps_ns)]
    mean = sum(gaps) / len(gaps)
    rate = 1.0 / mean if mean > 0 else math.inf
    return (f"average rate: {rate:.3f} Hz  min: {min(gaps):.6f} s  max: {max(gaps):.6f} s  "
            f"std dev: {statistics.pstdev(gaps):.6f} s  window: {len(stamps_ns)}")


def hz(node, topic: str, window: int, duration: float) -> None:
    from eha_control.nodes.polled import PolledInputs

    cls = topic_type(node, topic)
    inputs = PolledInputs(node)
    stamps: list[int] = []
    sub = inputs.add(cls, topic, qos_for(node, topic), lambda _d, info: stamps.append(info["received_timestamp"]),
                     raw=True)
    # the duration counts from the first message: matching a new reader to the writer can take seconds
    t_first_by = time.monotonic() + wait_s()
    t_end = math.inf
    t_print = math.inf
    try:
        while time.monotonic() < t_end:
            inputs.wait((sub,), 0.05)
            inputs.take_all()  # polled: nothing for an executor to serve
            del stamps[:-window]
            now = time.monotonic()
            if stamps and t_print == math.inf:
                t_end = now + duration if duration > 0 else math.inf
                t_print = now + HZ_PRINT_S
            elif not stamps and now > t_first_by:
                raise ToolError(f"no message on {topic} in {wait_s():g} s")
            if now >= t_print:
                print(rate_line(stamps), flush=True)
                t_print += HZ_PRINT_S
    finally:
        inputs.destroy()


def to_text(msg: Any, indent: str = "") -> str:
    """A message as YAML-like text (fields in order; arrays inline)."""
    lines = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            lines.append(f"{indent}{name}:")
            lines.append(to_text(v, indent + "  "))
        elif isinstance(v, (list, tuple)) and v and hasattr(v[0], "get_fields_and_field_types"):
            lines.append(f"{indent}{name}:")
            for item in v:
                body = to_text(item, indent + "  ")
                lines.append(f"{indent}- " + body.lstrip())
        else:
            lines.append(f"{indent}{name}: {list(v) if hasattr(v, 'tolist') or isinstance(v, tuple) else v!r}")
    return "\n".join(lines)


def echo(node, topic: str, count: int) -> None:
    import rclpy

    cls = topic_type(node, topic)
    seen = [0]

    def show(msg: Any) -> None:
        if count and seen[0] >= count:
            return
        print(to_text(msg) + "\n---", flush=True)
        seen[0] += 1

    node.create_subscription(cls, topic, show, qos_for(node, topic))
    while not count or seen[0] < count:
        rclpy.spin_once(node, timeout_sec=0.1)


def run_cli(args: argparse.Namespace) -> int:
    WAIT[0] = args.wait
    try:
        with tool_node("eha_topic") as node:
            if args.action == "list":
                for name, types in discovered_topics(node):
                    print(f"{name} [{', '.join(types)}]  publishers {node.count_publishers(name)}, "
                          f"subscribers {node.count_subscribers(name)}")
                return 0
            if not args.topic:
                raise ToolError(f"topic {args.action} TOPIC: the topic is missing")
            if args.action == "hz":
                hz(node, args.topic, args.window, args.duration or 0.0)
            else:
                echo(node, args.topic, args.count)
    except ToolError as exc:
        print(f"eha.sh topic: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    return 0
