"""The preamble the nodes that answer others' samples share (dob_node, controller_node, reference_node): their
parameters, period and mode, their live parameter changes and their realtime scheduling."""
from __future__ import annotations

from rclpy.node import Node

from eha_control.nodes.params import declare_params, make_param_callback
from eha_control.nodes.scheduling import prepare_realtime


class AnsweringNode(Node):
    """A node that answers the plant's samples; the start handshake waits for its `ready_role`."""

    ready_role = ""  # announced on /eha/ready once the start gate passed (ready.announce_ready)

    def __init__(self, name: str, specs: dict[str, tuple], composed: bool) -> None:
        """`composed`: held by chain_node, which steps it and sets the scheduling of the whole process."""
        super().__init__(name)
        self.composed = composed
        self.specs = specs  # the node's parameter specs (param_specs) [-]
        self.p = declare_params(self, specs, name)
        self.dt = 1.0 / float(self.p["rate_hz"])  # the node's period [s]
        self.lockstep = bool(self.p["lockstep"])  # simulation time (/clock) instead of realtime

    def apply_params(self, new: dict) -> str | None:
        """A live parameter change: None when applied, else why it is refused."""
        raise NotImplementedError

    def accept_live_changes(self, fixed: tuple[str, ...]) -> None:
        """Live changes of every parameter but `fixed` go through the spec checks, then apply_params."""
        self.add_on_set_parameters_callback(make_param_callback(self, self.specs, self.p, self.apply_params,
                                                                fixed=fixed))

    def schedule_realtime(self) -> None:
        """Realtime and alone in its process: 1 ns timer slack and the node's rt_priority (SCHED_FIFO)."""
        if not self.lockstep and not self.composed:
            prepare_realtime(self, int(self.p["rt_priority"]))
