"""eha_control: DOB-based position tracking control of an electrohydraulic actuator.

The ROS-free core lives in `observer`, `controller`, `reference` and `simulate`; the ROS 2
node modules in `eha_control.nodes` only wire parameters, topics and timers to it.
"""
