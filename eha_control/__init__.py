"""eha_control: DOB-based position tracking control of an electrohydraulic actuator (Kim et al., TCST 2013).

The ROS-free core: `model` (the EHA parameters and equations (6)-(7)), `control` (the tracking laws, the
disturbance estimators, the reference, the damping design, the paper's cases), `rt` (the deadline loop and
its statistics), `bag` (MCAP bags and CDR without message objects), `config` and `param_specs` (parameters),
`topics` (the graph's topic names), `stamps` (message stamps and sample values). `canbus` drives the rig
over CAN; the simulated plant is `eha_sim`. The ROS 2 nodes in `nodes` only wire parameters, topics and
timers to the core; `tools` holds ./eha.sh's subcommands (one module each in `tools.commands`).

BLAS runs on one thread in every process of the package (unless the environment already says otherwise):
the nodes' matrices are tiny, and OpenBLAS's thread pool only costs. On this project's 2-core VM with the
cores busy, the controller's start-up damping design took 13.1 s of wall time and 5.3 s of CPU with the
default pool against 0.72 s and 0.93 s on one thread (measured 2026-12-21); the composed chain, built
member by member, then missed its 40 s start guard.
"""
import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")  # before numpy is imported anywhere in the process

__all__ = ["bag", "canbus", "config", "control", "model", "nodes", "param_specs", "rt", "stamps", "tools", "topics"]
