"""reference_node: /eha/reference as trajectory points at dt spacing (the controller takes the jerk from them).

Each message holds the points (one period apart) up to the next message plus horizon_margin.
Lockstep: a message goes out one period before the previous one runs out (see on_state).
Realtime: one every publish_period; the controller samples them at any state time and sees a
late reference as stale.
"""
from __future__ import annotations

import math

from builtin_interfaces.msg import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from eha_control.nodes.common import (
    EHA_QOS,
    TOPIC_REF,
    TOPIC_STATE,
    declare_params,
    make_param_callback,
    run,
    set_stamp,
    stamp_ns,
    write_summary,
)
from eha_control.param_specs import REFERENCE
from eha_control.reference import Reference


class ReferenceNode(Node):
    def __init__(self) -> None:
        super().__init__("reference_node")
        self.p = declare_params(self, REFERENCE, "reference_node")
        self.ref = Reference.from_dict(self.p)
        self.dt = 1.0 / float(self.p["rate_hz"])
        self.period_ns = int(round(1e9 * self.dt))
        # points per message: up to the next message plus the margin (>= 2: the last one gives the jerk)
        self.n_points = max(2, 1 + math.ceil(
            (float(self.p["publish_period"]) + float(self.p["horizon_margin"])) / self.dt - 1e-9))
        self.count = 0
        self.last_ns = -1  # start of the last trajectory sent [ns]
        self.last_state_ns = -1  # newest state sample seen (lockstep) [ns]
        self.pub = self.create_publisher(JointTrajectory, TOPIC_REF, EHA_QOS)
        self.add_on_set_parameters_callback(make_param_callback(
            self, REFERENCE, self.p, self.apply_params,
            fixed=("rate_hz", "lockstep", "publish_period", "horizon_margin")))
        self.lockstep = bool(self.p["lockstep"])
        self.t0_ns: int | None = None  # realtime: reference time 0 = the first state sample [system clock, ns]
        self.sub = self.create_subscription(JointState, TOPIC_STATE, self.on_state, EHA_QOS)
        if not self.lockstep:
            self.create_timer(float(self.p["publish_period"]), self.on_timer)

    def apply_params(self, new: dict) -> str | None:
        try:
            self.ref = Reference.from_dict(new)
        except (TypeError, ValueError, KeyError) as exc:
            return str(exc)
        return None

    def on_state(self, msg: JointState) -> None:
        """Lockstep: keep a trajectory ahead of the samples; realtime: take the start time only.

        The reference is known in advance, so a message of n_points is sent one period before the
        previous one runs out (every n_points - 2 samples): it stays off the period's critical path
        (state -> d_hat -> current), and the controller samples it at each state's stamp.
        """
        t_ns = stamp_ns(msg.header.stamp)
        if not self.lockstep:  # realtime: only the start time is taken from the plant
            if self.t0_ns is None:
                self.t0_ns = t_ns
            return
        if self.last_ns < 0:  # first sample: from t_0
            self.publish(t_ns)
        elif t_ns <= self.last_state_ns:  # the plant's retry of an answered sample: a message may be lost
            self.publish(self.last_ns)
        elif t_ns + self.period_ns > self.last_ns + (self.n_points - 2) * self.period_ns:
            self.publish(t_ns + self.period_ns)  # the next sample would need the last point's successor
        self.last_state_ns = max(self.last_state_ns, t_ns)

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
        msg = JointTrajectory(joint_names=["piston"])
        set_stamp(msg.header.stamp, stamp)
        t = (stamp if t_ref_ns is None else t_ref_ns) * 1e-9
        for i in range(self.n_points):
            x, v, a, _ = self.ref(t + i * self.dt)
            dns = int(round(i * self.dt * 1e9))
            msg.points.append(JointTrajectoryPoint(positions=[x], velocities=[v], accelerations=[a],
                                                   time_from_start=Duration(sec=dns // 10**9, nanosec=dns % 10**9)))
        self.pub.publish(msg)
        self.last_ns = stamp
        self.count += 1

    def on_shutdown(self) -> None:
        write_summary(self.p["summary_path"], {"node": "reference_node", "published": {TOPIC_REF: self.count}})


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(ReferenceNode, args))


if __name__ == "__main__":
    main()
