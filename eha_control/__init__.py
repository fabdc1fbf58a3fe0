"""eha_control: DOB-based position tracking control of an electrohydraulic actuator (Kim et al., TCST 2013).

The ROS-free core: `model` (the EHA parameters and equations (6)-(7)), `control` (the tracking laws, the
disturbance estimators, the reference, the damping design, the paper's cases), `rt` (the deadline loop and
its statistics), `bag` (MCAP bags and CDR without message objects), `config` and `param_specs` (parameters),
`topics` (the graph's topic names), `stamps` (message stamps and sample values). `canbus` drives the rig
over CAN; the simulated plant is `eha_sim`. The ROS 2 nodes in `nodes` only wire parameters, topics and
timers to the core; `tools` holds ./eha.sh's subcommands (one module each in `tools.commands`).
"""

__all__ = ["bag", "canbus", "config", "control", "model", "nodes", "param_specs", "rt", "stamps", "tools", "topics"]
