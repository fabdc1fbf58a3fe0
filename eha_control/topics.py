"""The graph's topic names and the recorded topics with their ROS message types (ROS-free: no rclpy import)."""
from __future__ import annotations

__all__ = ["RECORDED_TOPICS", "TOPIC_APPLIED", "TOPIC_DHAT", "TOPIC_READY", "TOPIC_RECORDER_READY", "TOPIC_REF",
           "TOPIC_SIM_DISTURBANCE", "TOPIC_STATE", "TOPIC_VALVE"]

TOPIC_STATE = "/eha/state"  # plant (or CAN bridge) -> x1, x2 and the force A*x3 (sensor_msgs/JointState)
TOPIC_REF = "/eha/reference"  # reference -> trajectory points of x1d (trajectory_msgs/JointTrajectory)
TOPIC_DHAT = "/eha/disturbance_estimate"  # DOB -> d_hat (geometry_msgs/WrenchStamped)
TOPIC_VALVE = "/eha/valve_current"  # controller -> commanded current u (std_msgs/Float64)
TOPIC_APPLIED = "/eha/applied_current"  # plant (or CAN bridge) -> current after the valve guard (std_msgs/Float64)
TOPIC_RECORDER_READY = "/eha/recorder/ready"  # recorder -> every data topic matched (std_msgs/Bool, latched)
# Answering nodes announce on TOPIC_READY (std_msgs/String, latched: one sample per writer) that their
# start gate passed; the plant or bridge with `wait_for_answers` starts only once every role is there.
TOPIC_READY = "/eha/ready"
TOPIC_SIM_DISTURBANCE = "/eha/sim/disturbance"  # offline cases' bags: the true load d (geometry_msgs/WrenchStamped)

# What recorder_node writes into a bag and live_node serves: topic -> ROS message type name
RECORDED_TOPICS = {
    TOPIC_STATE: "sensor_msgs/msg/JointState",
    TOPIC_REF: "trajectory_msgs/msg/JointTrajectory",
    TOPIC_DHAT: "geometry_msgs/msg/WrenchStamped",
    TOPIC_VALVE: "std_msgs/msg/Float64",
    TOPIC_APPLIED: "std_msgs/msg/Float64",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
