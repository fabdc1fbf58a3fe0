"""chain_node: the 1 kHz chain's nodes in one process (plant_node or can_bridge_node, dob_node,
controller_node; reference_node if asked), on one thread and one executor.

Each member is the very node that runs alone under `ros2 run` (its name, parameters, services, topics
and QoS), so the recorder, replay, report and every ROS tool see the same graph, and every topic is
still published. What the chain changes is who runs them: Fast DDS delivers a sample to a reader of
the same process inside publish() (publish + take: 14 us median, measured), so the chain takes each
member's polled inputs right after the member before it published, and a state goes read -> DOB ->
control -> write without a wake-up between the steps (docs/design.md "Composed chain").

Lockstep: a pass over the members is one period (the DOB answers the state, the controller the state,
d_hat and reference, the plant the current, which publishes the next state). Realtime sim: the plant's
deadline loop steps, and each of its steps runs the DOB, the controller and the plant's taking of the
current. CAN with `chain_io` (the default): the chain's thread is the bridge's I/O loop: it receives each
frame, publishes the state, has the DOB and the controller answer it and sends its VALVE_CMD before the next
frame is read. CAN with the I/O child: the chain's thread waits on the child's pipe and takes one record at a
time: a state is published, answered by the DOB and the controller, and its current handed to the I/O child
before the next record is read. Either way every sample is answered in order, also when several arrive at
once.

Faults: an exception in the DOB's or the controller's step latches a fault: the controller publishes
0 mA at once and neither is stepped again, the valve's watchdog (plant, CAN I/O child, driver) holds
0 mA, /diagnostics says ERROR, a lockstep run ends, and the process exits 1. An exception in the plant,
the bridge or a callback the executor runs (timers, services, a composed reference) ends the process
(the CAN I/O child then sends 0 mA on its own; with `chain_io` the driver's watchdog does, docs/faults.md).
"""
from __future__ import annotations

import importlib
import math
import select
import sys
import time
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.executor import SERVICE_PERIOD_S
from eha_control.nodes.logs import warm_up_logging
from eha_control.nodes.member import CanSource, ChainMember, Controller, Estimator, Looped, Recorder, SimSource, Ticked
from eha_control.nodes.params import declare_params
from eha_control.nodes.polled import Polled, Waiter
from eha_control.nodes.ready import pass_start_gate
from eha_control.nodes.runner import ros_main
from eha_control.nodes.scheduling import prepare_realtime, process_settings
from eha_control.param_specs import CHAIN, check_members
from eha_control.rt.loop import no_gc

if TYPE_CHECKING:
    from eha_control.canbus.bridge import CanBridge

DIAG_PERIOD_S = 1.0  # the chain's own /diagnostics [s]
GIL_SWITCH_S = 0.0005  # sys.setswitchinterval of the chain's process [s]
RUNNING_CHECK_S = 0.005  # CAN loop: how often it asks whether to stop (a stop takes effect this much later) [s]
SERVE_EVENTS_MAX = 8  # lockstep, nothing queued for the chain: executor events served before it waits [-]


# Each member by name, as a component container loads its components: imported only when held, so a chain of
# can_bridge_node, dob_node and controller_node on the rig PC needs no simulator (test_layout.py checks it)
MEMBER_CLASSES = {
    "plant_node": "eha_control.nodes.plant_node:PlantNode",
    "can_bridge_node": "eha_control.nodes.can_bridge_node:CanBridgeNode",
    "dob_node": "eha_control.nodes.dob_node:DobNode",
    "controller_node": "eha_control.nodes.controller_node:ControllerNode",
    "reference_node": "eha_control.nodes.reference_node:ReferenceNode",
    "recorder_node": "eha_control.nodes.recorder_node:RecorderNode",
}


def member_class(name: str) -> Callable[..., Node]:
    """The node class of a member (its module imported now)."""
    module, _, cls = MEMBER_CLASSES[name].partition(":")
    return getattr(importlib.import_module(module), cls)


def member_factory(name: str) -> Callable[[], Node]:
    """The composed constructor of a member node."""
    cls = member_class(name)
    return lambda: cls(composed=True)


class ChainNode(Node):
    """The chain's own node: its parameters (members, scheduling), faults and /diagnostics."""

    def __init__(self) -> None:
        super().__init__("chain_node")
        self.p = declare_params(self, CHAIN, "chain_node")
        self.members = check_members(list(self.p["members"]))
        self.fault = ""  # "<member>: <exception>" once a member's step raised (latched)
        self.exit_code = 0
        self.done = False
        self.counts = {"passes": 0, "member_faults": 0, "waits": 0}
        self.inject = parse_inject(str(self.p["fault_inject"]), self.members)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(DIAG_PERIOD_S, self.publish_diagnostics)

    def publish_diagnostics(self) -> None:
        vals = {"members": " ".join(self.members), **{k: float(v) for k, v in self.counts.items()}}
        self.pub_diag.publish(diagnostics(self, "eha/chain", vals, 2 if self.fault else 0, self.fault or "ok"))

    def on_shutdown(self) -> None:
        write_summary(self.p["summary_path"], {"node": "chain_node", "members": self.members, "fault": self.fault,
                                               "counts": self.counts, "published": {}})


def parse_inject(spec: str, members: list[str]) -> tuple[str, int] | None:
    """fault_inject 'member:N' (a test of the fault path: that member's step raises once it answered N samples)."""
    if not spec:
        return None
    name, _, n = spec.partition(":")
    if name not in ("dob_node", "controller_node") or name not in members or not n.isdigit():
        raise ValueError(f"chain_node: fault_inject {spec!r} is not 'dob_node:N' or 'controller_node:N'")
    return name, int(n)


class InjectedFault(RuntimeError):
    """Raised by fault_inject in place of a member's step."""


class Chain:
    """Runs the members: one pass = the DOB, then the controller, then the source, each on what is queued."""

    def __init__(self, head: ChainNode, members: dict[str, ChainMember], executor: Any) -> None:
        self.head = head
        self.executor = executor
        # each member's role by its name (check_members checked the names)
        self.src = cast("SimSource | CanSource", members.get("plant_node") or members["can_bridge_node"])
        self.dob = cast(Estimator, members["dob_node"])
        self.ctl = cast(Controller, members["controller_node"])
        # takes and writes its queues every poll_period (record_due)
        self.rec = cast("Recorder | None", members.get("recorder_node"))
        ref = cast("Ticked | None", members.get("reference_node"))
        self.ref = ref if ref is not None and not bool(self.src.p["lockstep"]) else None  # realtime: tick()
        self.lockstep = bool(self.src.p["lockstep"])
        self.dt = float(self.ctl.dt)
        subs: list[Polled] = [s for m in members.values() for s in getattr(getattr(m, "inputs", None), "subs", ())]
        self.waiter = Waiter(head.context, len(subs))
        self.subs = subs
        self.served = time.monotonic()

    # --- one pass --------------------------------------------------------------------------------
    def guarded(self, name: str, step: Callable[[], bool]) -> bool:
        """A member's step; an exception latches the chain's fault (0 mA) instead of ending the loop."""
        if self.head.fault:
            return False
        try:
            inj = self.head.inject
            if inj is not None and inj[0] == name and self.answered(name) >= inj[1]:
                raise InjectedFault(f"fault_inject after {inj[1]} answers")
            return step()
        except Exception as exc:  # noqa: BLE001 - any failure of a member's code is a fault, never a dead loop
            self.fail(name, exc)
            return False

    def answered(self, name: str) -> int:
        """Samples the member has answered so far (fault_inject counts these)."""
        return self.dob.counts["answered"] if name == "dob_node" else self.ctl.counts["published"]

    def fail(self, name: str, exc: BaseException) -> None:
        h = self.head
        h.fault = f"{name}: {type(exc).__name__}: {exc}"
        h.counts["member_faults"] += 1
        h.exit_code = 1
        try:  # 0 mA now, not only when the valve's watchdog runs out
            self.ctl.publish_u(0.0)
        except Exception:  # noqa: BLE001 - the watchdog still holds 0 mA
            pass
        h.get_logger().error(f"{h.fault}; commanding 0 mA, the chain steps no DOB or controller any more\n"
                             + "".join(traceback.format_exception(exc)).rstrip())
        h.publish_diagnostics()
        if self.lockstep:  # simulation time cannot go on without a controller
            h.done = True

    def answer(self, realtime: bool) -> bool:
        """The DOB and the controller on what is queued (realtime: a control step per new state, at the time
        it runs); True if anything was taken."""
        took = self.guarded("dob_node", self.dob.pump)
        took |= self.guarded("controller_node", self.control_now if realtime else self.ctl.pump)
        self.head.counts["passes"] += 1
        return took

    def control_now(self) -> bool:
        return self.ctl.step_on_state(time.monotonic())

    def serve(self, timeout: float = 0.0) -> None:
        """Timers, services and the executor's subscriptions (the reference's /clock); the recorder when due."""
        self.served = time.monotonic()
        self.record_due(self.served)
        self.executor.spin_once(timeout_sec=timeout)

    def serve_due(self) -> None:
        now = time.monotonic()
        self.record_due(now)
        if now - self.served >= SERVICE_PERIOD_S:
            self.serve()

    def record_due(self, now: float) -> None:
        """The recorder when its poll_period has passed; a composed realtime reference when its message is due."""
        if self.ref is not None:
            self.ref.tick()
        if self.rec is not None:
            self.rec.take_due(now)

    def drain_recorder(self) -> None:
        """After the loop: the recorder takes in what DDS still holds (the other processes' last messages)."""
        if self.rec is not None:
            self.rec.drain(self.serve)

    # --- the three drivers ---------------------------------------------------------------------
    def run_lockstep(self, running: Callable[[], bool]) -> None:
        while running():
            took = self.answer(False)
            took |= self.src.pump()  # the current: the plant advances and publishes the next state
            if took:
                self.serve_due()
                continue
            if not self.serve_until_progress():
                self.head.counts["waits"] += 1
                self.waiter.wait(self.subs, SERVICE_PERIOD_S)

    def serve_until_progress(self) -> bool:
        """Nothing to do on what is queued: the executor's events one at a time (a /clock to the reference and
        to the members' sim-time clocks, a timer), until a pass takes something; False if none did."""
        for _ in range(SERVE_EVENTS_MAX):
            self.serve()
            if self.answer(False) | self.src.pump():
                return True
        return False

    def run_realtime_sim(self, running: Callable[[], bool]) -> None:
        plant = cast(SimSource, self.src)  # no can_bridge_node: plant_node
        loop = cast(Looped, plant).loop
        cast(Looped, self.ctl).loop = loop  # its diagnostics report the loop that steps it

        def step(now: float) -> None:
            plant.realtime_step(now)  # the state of this period ...
            self.answer(True)  # ... its d_hat and its current ...
            plant.pump()  # ... applied from now on

        loop.step = step
        warm_up_logging()
        loop.run(self.serve, running)

    def run_can(self, running: Callable[[], bool]) -> None:
        bridge = cast(CanSource, self.src)  # run_can: can_bridge_node
        io = bridge.take_over_bridge()
        if io is not None:  # chain_io: receive, answer and send in this thread
            warm_up_logging()
            with no_gc():
                self._drive_inline(io, running)
            return
        fd = bridge.take_over_io()
        warm_up_logging()
        if fd is None:  # in-process bus: the bridge's I/O thread publishes, delivered here inside publish()
            waits = [self.dob.sub_state]
            while running():
                self.waiter.wait(waits, self.dt)
                self.answer(True)
                bridge.pump()
                self.serve_due()
            return
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        timeout_ms = 1e3 * self.dt
        with no_gc():
            self._drive_can(poller, timeout_ms, running)

    def _drive_inline(self, io: CanBridge, running: Callable[[], bool]) -> None:
        """`chain_io`: the bridge's loop with the DOB, the controller and the valve command inside it."""
        bridge = cast(CanSource, self.src)

        def answer() -> None:
            self.answer(True)
            bridge.pump()  # the current, into the guard before its VALVE_CMD

        io.run_answering(answer, self.serve_due, throttled(running, RUNNING_CHECK_S))

    def _drive_can(self, poller: select.poll, timeout_ms: float, running: Callable[[], bool]) -> None:
        bridge = cast(CanSource, self.src)  # run_can: can_bridge_node
        still_running = throttled(running, RUNNING_CHECK_S)
        while still_running():
            if poller.poll(timeout_ms):
                while bridge.drain_one():  # a state is answered before the next record is read
                    self.answer(True)
                    bridge.pump()
                    self.serve_due()
            else:  # no record for a period: the controller's own stale check (state_timeout) still runs
                self.answer(True)
                bridge.pump()
            self.serve_due()


def throttled(running: Callable[[], bool], period: float) -> Callable[[], bool]:
    """`running`, asked at most once per `period` [s] (True in between): rclpy.ok() and each member's done flag
    were 7 % of the CAN loop's busy samples in a py-spy profile when asked every period."""
    check_at = -math.inf
    last = True

    def ask() -> bool:
        nonlocal check_at, last
        now = time.monotonic()
        if now >= check_at:
            check_at, last = now + period, running()
        return last

    return ask


def main(args: list[str] | None = None) -> None:
    members: dict[str, Any] = {}  # the member nodes by name (their roles: nodes/member.py)

    def build(nodes: list[Node]) -> None:
        # another thread holding the GIL (the composed recorder's bag writer) gives it up within 0.5 ms when the
        # 1 kHz thread asks, not the default 5 ms
        sys.setswitchinterval(GIL_SWITCH_S)
        head = ChainNode()
        nodes.append(head)
        for name in head.members:
            members[name] = member_factory(name)()
            nodes.append(members[name])
        process_settings(head)
        src = members.get("plant_node") or members["can_bridge_node"]
        realtime = not bool(src.p["lockstep"])
        if realtime:  # every thread of the process, DDS's included (after they exist)
            prepare_realtime(head, int(head.p["rt_priority"]))
        rec = members.get("recorder_node")
        if rec is not None:  # its bag writer thread: below the chain, never preempted while it holds the GIL
            why = rec.schedule_writer(int(head.p["rt_priority"]) if realtime else 0)
            if why:
                head.get_logger().warning(f"bag writer scheduling not applied ({why})")

    def body(nodes: list[Node], executor: Any, running: Callable[[], bool]) -> int:
        head = cast(ChainNode, nodes[0])  # build's first node
        for node in nodes[1:]:  # DOB, controller, reference: matched both ways, then announced
            pass_start_gate(node, running)
        chain = Chain(head, members, executor)
        try:
            if "can_bridge_node" in members:
                chain.run_can(running)
            elif chain.lockstep:
                chain.run_lockstep(running)
            else:
                chain.run_realtime_sim(running)
            chain.drain_recorder()
        finally:
            chain.waiter.destroy()
        return max(int(getattr(n, "exit_code", 0)) for n in nodes)

    raise SystemExit(ros_main(build, body, args))


if __name__ == "__main__":
    main()
