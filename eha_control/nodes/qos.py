"""The nodes' DDS settings: QoS profiles of the /eha topics and the Fast DDS XML profile (config/fastdds.xml)."""
from __future__ import annotations

import os
import sys

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from eha_control.config import config_file

# Reliable, deep queues: at 1 kHz nothing may be dropped between nodes or into the recorder.
# VOLATILE: a restarted controller must act on fresh samples only, never on history; the
# recorder instead gates the start of a run (see recorder_node: /eha/recorder/ready).
EHA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
# Latched status topics (the recorder's ready flag): late subscribers get the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /eha/ready: one keyless topic, a latched sample per writer: the reader's history must hold one per writer
# (depth 1 kept only the last of three that arrived together; measured)
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=16, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
FASTDDS_PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x XML profiles (config/fastdds.xml)


def use_fastdds_profiles() -> None:
    """Load config/fastdds.xml (reliable writers: heartbeat and NACK suppression 0.1 s) unless the
    user set their own file; before rclpy.init, which creates the DDS participant."""
    if FASTDDS_PROFILES_ENV not in os.environ:
        try:
            os.environ[FASTDDS_PROFILES_ENV] = str(config_file("fastdds.xml"))
        except FileNotFoundError as exc:  # an incomplete install: Fast DDS defaults, said once
            print(f"warning: {exc}; Fast DDS runs with its defaults (docs/design.md)", file=sys.stderr)
