"""Thin ROS 2 node shells around the eha_control core."""

__all__ = ["answering", "can_bridge_node", "chain_node", "controller_node", "diagnostics", "dob_node", "executor",
           "live_node", "logs", "member", "params", "plant_node", "polled", "qos", "ready", "recorder_node",
           "reference_node", "replay_node", "runner", "scheduling"]
