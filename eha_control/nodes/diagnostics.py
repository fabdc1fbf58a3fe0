"""What a node reports: its /diagnostics status and its end-of-run JSON summary."""
from __future__ import annotations

import json
import os
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node


def diagnostics(node: Node, name: str, values: dict[str, Any], level: int = 0, message: str = "ok") -> DiagnosticArray:
    """A DiagnosticArray of one status `name` (level 0 OK, 1 WARN, 2 ERROR) with `values` as key/value strings."""
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    st = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="eha")
    st.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in values.items()]
    msg.status = [st]
    return msg


def write_summary(path: str, data: dict[str, Any]) -> None:
    """The node's end-of-run JSON, with the CPU time the process used (all threads) [s]."""
    if path:
        data = {**data, "cpu_s": time.process_time(), "pid": os.getpid()}
        with open(path, "w") as f:
            json.dump(data, f, indent=1, default=float)
