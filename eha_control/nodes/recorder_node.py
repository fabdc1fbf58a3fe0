"""recorder_node: every /eha topic, /clock and /diagnostics into one MCAP bag (rosbag2 layout).

Subscriptions are raw (CDR bytes straight into the bag, no deserialization); chunks are flushed
at least every flush_period so a killed recorder leaves a bag readable up to its last chunk.
The run's parameters are stored as a metadata record and the params file as an attachment.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from eha_control.bag import BagWriter
from eha_control.config import load_params
from eha_control.nodes.common import (
    EHA_QOS,
    TOPIC_APPLIED,
    TOPIC_DHAT,
    TOPIC_REF,
    TOPIC_STATE,
    TOPIC_VALVE,
    declare_params,
    run,
    write_summary,
)
from eha_control.param_specs import RECORDER

TOPICS = {
    TOPIC_STATE: JointState, TOPIC_REF: JointTrajectory, TOPIC_DHAT: WrenchStamped, TOPIC_VALVE: Float64,
    TOPIC_APPLIED: Float64, "/clock": Clock, "/diagnostics": DiagnosticArray,
}


def type_name(cls: type) -> str:
    mod = cls.__module__.split(".")
    return f"{mod[0]}/msg/{cls.__name__}"


def params_metadata(params_file: str) -> dict[str, str]:
    """Flattened `node.param -> value` strings of the run's effective parameters."""
    params = load_params(params_file or None)
    return {f"{node}.{k}": repr(v) for node, vals in params.items() for k, v in vals.items()}


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder_node")
        self.p = declare_params(self, RECORDER, "recorder_node")
        out = self.p["output"] or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S") + ".mcap")
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        self.path = out
        self.bag = BagWriter(out, chunk_size=int(self.p["chunk_size"]))
        self.bag.add_metadata("eha_params", params_metadata(self.p["params_file"]))
        if self.p["params_file"]:
            self.bag.add_attachment("params.yaml", Path(self.p["params_file"]).read_bytes(), "application/yaml")
        self.received = {t: 0 for t in TOPICS}
        for topic, cls in TOPICS.items():
            self.bag.add_topic(topic, type_name(cls))
            qos = EHA_QOS if topic.startswith("/eha") or topic == "/clock" else QoSProfile(depth=100)
            self.create_subscription(cls, topic, self._writer(topic), qos, raw=True)
        self.create_timer(float(self.p["flush_period"]), self.bag.flush)
        self.get_logger().info(f"recording to {out}")

    def _writer(self, topic: str):
        def cb(data: bytes) -> None:
            self.bag.write(topic, data, self.get_clock().now().nanoseconds)
            self.received[topic] += 1
        return cb

    def on_shutdown(self) -> None:
        self.bag.close()
        write_summary(self.p["summary_path"], {"node": "recorder_node", "bag": self.path, "received": self.received})
        self.get_logger().info(f"bag closed: {self.path} ({sum(self.received.values())} messages)")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(RecorderNode, args))


if __name__ == "__main__":
    main()
