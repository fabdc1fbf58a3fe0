"""live_node: a Foxglove WebSocket server (foxglove-sdk) serving the run's topics as they arrive.

Off the 1 kHz chain, in a process of its own at a low priority: every poll_period it takes what its
raw subscriptions queued and sends the CDR bytes as received, on channels with the topics' `ros2msg`
schemas (the recorder's definitions), so the Foxglove app decodes them natively. Log times are the
DDS reception times. The server binds to `host` (127.0.0.1 unless told otherwise) and says where.
"""
from __future__ import annotations

import time

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile

from eha_control.bag.mcap_io import message_class, message_definition
from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.params import declare_params
from eha_control.nodes.polled import PolledInputs, topic_handler
from eha_control.nodes.qos import EHA_QOS
from eha_control.nodes.runner import run
from eha_control.param_specs import LIVE
from eha_control.topics import RECORDED_TOPICS

# /eha/* and /clock as the graph sends them, reliable, 10 s deep (as the recorder): a view that falls
# further behind loses the oldest, counted from the gaps in the writers' sequence numbers
LIVE_QOS = QoSProfile(history=EHA_QOS.history, depth=10_000, reliability=EHA_QOS.reliability,
                      durability=EHA_QOS.durability)
DIAG_PERIOD_S = 1.0  # /diagnostics of this node (sent and lost per topic) [s]
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"


def make_channel(topic: str, name: str, context: foxglove.Context) -> foxglove.Channel:
    """A Foxglove channel for a ROS topic of type `name` (pkg/msg/Type): CDR messages with the type's
    concatenated .msg definition."""
    schema = foxglove.Schema(name=name, encoding=SCHEMA_ENCODING, data=message_definition(name).encode())
    return foxglove.Channel(topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=context)


class LiveNode(Node):
    def __init__(self) -> None:
        super().__init__("live_node")
        self.p = declare_params(self, LIVE, "live_node")
        self.poll_period = float(self.p["poll_period"])
        self.fg = foxglove.Context()  # this node's channels and server only
        self.channels = {t: make_channel(t, name, self.fg) for t, name in RECORDED_TOPICS.items()}
        self.sent = {t: 0 for t in RECORDED_TOPICS}
        self.dropped = {t: 0 for t in RECORDED_TOPICS}  # lost before this node took them (its queue overflowed)
        self.last_seq: dict[str, int] = {}  # the last publication sequence number per topic
        host, port = str(self.p["host"]), int(self.p["port"])
        if not host:
            raise ValueError("live_node: host is empty (127.0.0.1: this machine only)")
        try:
            self.server = foxglove.start_server(name="eha_control", host=host, port=port, context=self.fg,
                                                message_backlog_size=int(self.p["backlog"]))
        except RuntimeError as exc:  # e.g. the port is taken
            raise ValueError(f"live_node: cannot serve on {host}:{port}: {exc}") from None
        self.inputs = PolledInputs(self)  # runner.run destroys them with the node
        for topic, name in RECORDED_TOPICS.items():
            qos = LIVE_QOS if topic.startswith("/eha") or topic == "/clock" else QoSProfile(depth=100)
            self.inputs.add(message_class(name), topic, qos, topic_handler(self.send, topic), raw=True)
        where = f"ws://{host}:{self.server.port}"
        local = host in ("127.0.0.1", "localhost", "::1")
        scope = "this machine only" if local else f"open to every client that reaches {host}"
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(DIAG_PERIOD_S, self.publish_diagnostics)
        self.get_logger().info(f"live view on {where} ({scope}); in Foxglove: Open connection -> Foxglove "
                                  "WebSocket, then import config/foxglove_layout.json")

    def poll(self) -> None:
        """Sleep poll_period, then send everything queued, in publication order."""
        time.sleep(self.poll_period)
        batch = self.inputs.take_batch()
        # losses are counted where a topic has one writer: the info carries no writer id, and the
        # sequence numbers of several writers interleave (/diagnostics always has several)
        subs = {sub.topic: sub for sub, _data, _info in batch}
        single = {topic for topic, sub in subs.items() if sub.publisher_count() == 1}
        for sub, data, info in batch:
            self.send(sub.topic, data, info, sub.topic in single)

    def send(self, topic: str, data: bytes, info: dict, one_writer: bool = False) -> None:
        self.channels[topic].log(data, log_time=int(info["received_timestamp"]))
        self.sent[topic] += 1
        seq, last = int(info.get("publication_sequence_number", 0)), self.last_seq.get(topic)
        if one_writer and last is not None and seq > last + 1:  # a gap in one writer's numbers: lost
            self.dropped[topic] += seq - last - 1
        self.last_seq[topic] = seq

    def publish_diagnostics(self) -> None:
        """What was sent and what the queues lost, per topic; WARN once anything was lost."""
        vals = {**{f"sent {t}": float(n) for t, n in self.sent.items()},
                **{f"dropped {t}": float(n) for t, n in self.dropped.items()}}
        lost = sum(self.dropped.values())
        self.pub_diag.publish(diagnostics(self, "eha/live", vals, 1 if lost else 0,
                                          f"fell behind: {lost} messages lost" if lost else "ok"))

    def on_shutdown(self) -> None:
        self.server.stop()
        lost = {t: n for t, n in self.dropped.items() if n}
        if lost:
            lines = ", ".join(f"{t} {n}" for t, n in lost.items())
            self.get_logger().warning(f"live view fell behind and lost {lines}")
        write_summary(self.p["summary_path"], {"node": "live_node", "sent": self.sent, "dropped": self.dropped})


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(LiveNode, args))


if __name__ == "__main__":
    main()
