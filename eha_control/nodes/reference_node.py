"""reference_node: /eha/reference as trajectory points at dt spacing (the controller takes the jerk from them).

Each message holds the points (one period apart) up to the next message plus horizon_margin.
Lockstep: one message per /clock (every clock_every periods), starting at the clock's time (see
on_clock); it hears no state at all. Realtime: one every publish_period from the first state's
time; the controller samples them at any state time and sees a late reference as stale.
"""
from __future__ import annotations

import math
import time

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from eha_control.bag.cdr_templates import JointTrajectoryCdr
from eha_control.control.reference import Reference
from eha_control.nodes.answering import AnsweringNode
from eha_control.nodes.diagnostics import write_summary
from eha_control.nodes.qos import EHA_QOS
from eha_control.nodes.runner import run
from eha_control.param_specs import REFERENCE
from eha_control.stamps import stamp_ns
from eha_control.topics import TOPIC_REF, TOPIC_STATE


class ReferenceNode(AnsweringNode):
    ready_role = "reference"

    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node, which sets the scheduling and, in realtime, calls `tick()` between
        its steps instead of a timer (served by the chain's executor only every SERVICE_PERIOD_S)."""
        super().__init__("reference_node", REFERENCE, composed)
        self.ref = Reference.from_dict(self.p)
        self.period_ns = round(1e9 * self.dt)
        # time from one message to the next: a /clock period in lockstep, publish_period in realtime [s]
        spacing = int(self.p["clock_every"]) * self.dt if self.lockstep else float(self.p["publish_period"])
        # points per message: up to the next message plus the margin (>= 2: the last one gives the jerk)
        self.n_points = max(2, 1 + math.ceil((spacing + float(self.p["horizon_margin"])) / self.dt - 1e-9))
        # pre-serialized: a typed 17-point message cost ~0.2 ms to build and convert, 100 times a second
        self.msg_cdr = JointTrajectoryCdr("piston", self.n_points, self.period_ns)
        self.count = 0
        self.last_ns = -1  # start of the last trajectory sent [ns]
        self.last_clock_ns = -1  # newest /clock seen (lockstep) [ns]
        self.pub = self.create_publisher(JointTrajectory, TOPIC_REF, EHA_QOS)
        self.accept_live_changes(fixed=("rate_hz", "lockstep", "publish_period", "horizon_margin", "clock_every"))
        self.t0_ns: int | None = None  # realtime: reference time 0 = the first state sample [system clock, ns]
        self.sub = None
        if self.lockstep:
            self.create_subscription(Clock, "/clock", self.on_clock, EHA_QOS)
        else:
            self.sub = self.create_subscription(JointState, TOPIC_STATE, self.on_state, EHA_QOS)
            self.t_next = 0.0  # composed: when tick() publishes next [s, monotonic]
            # a trajectory later than horizon_margin is a stale reference (0 mA): not behind the FIFO chain
            if not composed:
                self.create_timer(float(self.p["publish_period"]), self.on_timer)
            self.schedule_realtime()

    def apply_params(self, new: dict) -> str | None:
        try:
            self.ref = Reference.from_dict(new)
        except (TypeError, ValueError, KeyError) as exc:
            return str(exc)
        return None

    def on_clock(self, msg: Clock) -> None:
        """Lockstep: a trajectory from each new /clock time, reaching horizon_margin past the next one.

        The reference is known in advance: the controller samples the previous message until this
        one is due (horizon_margin later), so the reference stays off the period's critical path
        (state -> d_hat -> current) and the state goes to one subscriber fewer. A /clock at or
        before the newest one seen is the plant's retry: the last message may have been lost.
        """
        t_ns = stamp_ns(msg.clock)
        if t_ns <= self.last_clock_ns:
            self.publish(self.last_ns)
            return
        self.last_clock_ns = t_ns
        self.publish(t_ns)

    def on_state(self, msg: JointState) -> None:
        """Realtime: reference time 0 is the first state sample."""
        if self.t0_ns is None:
            self.t0_ns = stamp_ns(msg.header.stamp)

    def tick(self) -> None:
        """Composed realtime: publish when publish_period has passed since the last message."""
        if self.t0_ns is None:
            return
        now = time.monotonic()  # the check only (once per sample); the message's stamp is the node's clock
        if now >= self.t_next:
            self.t_next = now + float(self.p["publish_period"])
            self.on_timer()

    def on_timer(self) -> None:
        if self.t0_ns is None:
            return
        if self.sub is not None:  # realtime needs the first state only
            self.destroy_subscription(self.sub)
            self.sub = None
        now = self.get_clock().now().nanoseconds
        self.publish(now, now - self.t0_ns)

    def publish(self, stamp: int, t_ref_ns: int | None = None) -> None:
        """Points of x1d at reference time t_ref (= stamp in lockstep), header.stamp = stamp."""
        base_ns = stamp if t_ref_ns is None else t_ref_ns
        x, v, a = [], [], []
        for i in range(self.n_points):
            # exact point times (integer ns): overlapping messages carry bit-identical points, so a
            # lockstep sample is the same whichever of the two the controller takes it from
            xi, vi, ai, _ = self.ref((base_ns + i * self.period_ns) * 1e-9)
            x.append(xi)
            v.append(vi)
            a.append(ai)
        self.pub.publish(self.msg_cdr.serialize(stamp, x, v, a))
        self.last_ns = stamp
        self.count += 1

    def on_shutdown(self) -> None:
        write_summary(self.p["summary_path"], {"node": "reference_node", "published": {TOPIC_REF: self.count}})


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(ReferenceNode, args))


if __name__ == "__main__":
    main()
