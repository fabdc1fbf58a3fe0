"""plant_node: the simulated EHA (eha_sim) behind /eha/state, driven by /eha/valve_current.

Lockstep: publishes the state and /clock at t_k, waits for the period's valve current, integrates
to t_{k+1}. Realtime: an absolute-deadline loop samples the state every period; the plant is
integrated in real time with the applied current held (zero-order hold), a new command taking
effect when it arrives, as on a real valve; a watchdog applies 0 mA when commands stop.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from eha_control.bag.cdr_templates import Float64Cdr, JointStateCdr
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard
from eha_control.model.eha import EHAParams
from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.logs import EventLog
from eha_control.nodes.params import declare_params, make_param_callback
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS, LATCHED_QOS
from eha_control.nodes.ready import ReadyRoles
from eha_control.nodes.runner import run
from eha_control.nodes.scheduling import prepare_realtime
from eha_control.param_specs import PLANT
from eha_control.rt.loop import DeadlineLoop
from eha_control.rt.stats import LoopStats, Samples
from eha_control.stamps import set_stamp
from eha_control.topics import TOPIC_APPLIED, TOPIC_DHAT, TOPIC_RECORDER_READY, TOPIC_REF, TOPIC_STATE, TOPIC_VALVE
from eha_sim.plant import EHAPlant, RigEffects, SensorModel

START_SETTLE_S = 0.5  # after discovery, before the first lockstep sample [s]
GRAPH_POLL_S = 0.05  # graph readiness check period before the start [s]
# resend the state and /clock if no command arrives for this long: the DOB and the reference resend their
# answer (not recomputed); the controller answers each sample once, so its current is never taken twice [s]
LOCKSTEP_RETRY_S = 0.5


class PlantNode(Node):
    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node (nodes/chain_node.py), which runs it with the DOB and the controller:
        the valve current is a polled input in both modes, and the chain sets the scheduling."""
        super().__init__("plant_node")
        self.p = declare_params(self, PLANT, "plant_node")
        self.params = EHAParams.from_dict(self.p)
        self.plant = EHAPlant(self.params, int(self.p["substeps"]), RigEffects.from_dict(self.p))
        self.sensor = SensorModel.from_dict(self.p)
        self.dt = 1.0 / float(self.p["rate_hz"])
        self.period_ns = round(1e9 * self.dt)
        self.k = 0
        self.n_end = round(float(self.p["duration"]) / self.dt) if self.p["duration"] > 0 else None
        self.lockstep = bool(self.p["lockstep"])
        self.clock_every = int(self.p["clock_every"])  # lockstep: /clock every this many periods
        self.guard = ValveGuard(guard_limits(self.p))  # watchdog, clamp, stroke-limit stop, NaN rejection
        self.done = False
        self.exit_code = 0
        self.counts = {"state": 0, "clock": 0, "applied": 0, "valve_rx": 0, "valve_rejected": 0, "valve_stale": 0,
                       "retries": 0}
        self.t_wall_start = time.monotonic()
        self.loop_wall_s = float("nan")
        self.t_cmd = math.nan  # monotonic time the last accepted command was sent (realtime) [s]
        self.stats = LoopStats(self.dt)
        self.pub_state = self.create_publisher(JointState, TOPIC_STATE, EHA_QOS)
        self.pub_applied = self.create_publisher(Float64, TOPIC_APPLIED, EHA_QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", EHA_QOS) if self.lockstep else None
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if self.lockstep and not composed:
            self.valve_subscription = self.create_subscription(Float64, TOPIC_VALVE, self.on_valve, EHA_QOS)
            self.valve_writers = self.valve_subscription.get_publisher_count
        elif self.lockstep:  # the chain takes the current right after its controller published it
            self.inputs = PolledInputs(self)
            self.sub_valve = self.inputs.add(Float64, TOPIC_VALVE, EHA_QOS, lambda msg, _info: self.on_valve(msg))
            self.valve_writers = self.sub_valve.publisher_count
        else:  # polled, for DDS's source timestamp of each command (the events executor gives no message info)
            self.inputs = PolledInputs(self)  # runner.run destroys them with the node
            self.sub_valve = self.inputs.add(Float64, TOPIC_VALVE, EHA_QOS, self.on_valve_realtime)
            self.valve_writers = self.sub_valve.publisher_count
            self.serve_inputs = self.serve_valve
        self.recorder_ready = False
        self.create_subscription(Bool, TOPIC_RECORDER_READY, self.on_recorder_ready, LATCHED_QOS)
        self.answers = ReadyRoles(self)  # DOB, controller and reference announce that they answer
        self.add_on_set_parameters_callback(make_param_callback(
            self, PLANT, self.p, self.apply_params,
            fixed=("rate_hz", "substeps", "lockstep", "duration", "clock_every")))
        self.state_cdr = JointStateCdr("piston")  # /eha/state as ready CDR bytes (no message conversion)
        self.applied_cdr = Float64Cdr()
        self.clock_msg = Clock()
        self.started = False
        self.ready_since: float | None = None
        if self.lockstep:
            self.waiting_since = 0.0
            self.create_timer(GRAPH_POLL_S, self.lockstep_supervise)
            self.get_logger().info("lockstep: waiting for dob, controller, reference and subscribers")
        else:
            self.h_max = self.dt / int(self.p["substeps"])  # bound on the RK4 step [s]
            self.t_plant: float | None = None  # monotonic time the plant state refers to [s]
            self.u_applied = 0.0  # current held on the valve [mA]
            self.k_wait = 0  # loop steps spent waiting for the graph
            self.event = EventLog(self)
            self.watchdog_reaction_s = math.nan  # last command sent -> watchdog trip, at the last trip [s]
            # the loop period that ended at that trip's step: the reaction is at most watchdog_timeout
            # plus this (the step before saw the command fresh) [s]
            self.watchdog_reaction_step_s = math.nan
            self.reactions = Samples()  # watchdog_reaction_s of every trip [s]
            self.t_step = math.nan  # monotonic time of the last started step [s]
            self.wd_tripped = False  # the watchdog as the last step saw it (its trip and resume are logged)
            self.clock_offset_ns = time.time_ns() - time.monotonic_ns()  # system clock - monotonic [ns]
            self.t_state_pub = math.nan  # monotonic time of the last state publication [s]
            self.latency = Samples()  # state published -> next command received [s]
            self.loop = DeadlineLoop(self.dt, self.realtime_step)  # runner.run drives it
            if not composed:
                prepare_realtime(self, int(self.p["rt_priority"]))
            self.create_timer(1.0, self.publish_diagnostics)

    # --- parameters ---------------------------------------------------------------------------
    def apply_params(self, new: dict) -> str | None:
        try:
            params = EHAParams.from_dict(new)
            rig = RigEffects.from_dict(new)
        except (TypeError, ValueError) as exc:
            return str(exc)
        self.params = params  # single-threaded node: no step runs during this callback
        self.plant.p, self.plant.rig = params, rig
        self.guard.configure(guard_limits(new))
        self.sensor = SensorModel.from_dict(new)
        return None

    # --- common -------------------------------------------------------------------------------
    @property
    def fault(self) -> str:
        return self.guard.fault

    def guarded(self, now: float) -> float:
        """The ValveGuard's current for now [mA]; the first time the stroke limit latches, say so."""
        had_fault = self.fault
        ua, status = self.guard.applied(now, self.plant.x1)
        if status & GuardStatus.FAULT and not had_fault:
            self.get_logger().error(f"safe stop: {self.fault}; valve to 0 mA")
            self.publish_diagnostics()
        return ua

    def publish_sample(self, retry: bool = False) -> None:
        """The state at t_k; in lockstep also /clock every clock_every periods and on a retry.

        A retry resends /clock at t_k too: the reference node answers /clock, and its lost
        trajectory is sent again only if it hears something.
        """
        # Lockstep: simulation time k*T. Realtime: the system clock, shared with the reference.
        t_ns = self.k * self.period_ns if self.lockstep else time.time_ns()
        x1, x2, x3 = self.sensor.measure(*self.plant.state)
        # first: the state is what the rest of the period waits for
        self.pub_state.publish(self.state_cdr.serialize(t_ns, x1, x2, self.params.A * x3))
        self.counts["state"] += 1
        if self.pub_clock is not None and (retry or self.k % self.clock_every == 0):
            set_stamp(self.clock_msg.clock, t_ns)
            self.pub_clock.publish(self.clock_msg)
            self.counts["clock"] += 1

    def publish_applied(self, u: float) -> None:
        self.pub_applied.publish(self.applied_cdr.serialize(u))
        self.counts["applied"] += 1

    def publish_diagnostics(self) -> None:
        vals = {**self.stats.summary(), **{k: float(v) for k, v in self.counts.items()},
                "sim_time_s": self.k * self.dt, "x1_m": self.plant.x1,
                "watchdog_trips": float(self.guard.counts["watchdog_trips"]),
                "watchdog": "tripped" if self.guard.watchdog_active else "ok"}
        if not self.lockstep:
            vals.update(self.latency.summary("latency"), missed_deadlines=float(self.loop.missed),
                        watchdog_reaction_ms=1e3 * self.watchdog_reaction_s,
                        watchdog_reaction_step_ms=1e3 * self.watchdog_reaction_step_s)
        level = 2 if self.fault else (1 if self.guard.watchdog_active else 0)
        self.pub_diag.publish(diagnostics(self, "eha/plant", vals, level, self.fault or "ok"))

    def on_recorder_ready(self, msg: Bool) -> None:
        self.recorder_ready = bool(msg.data)

    def graph_ready(self, now: float) -> bool:
        """True (once, then `started`) when the graph has been complete for START_SETTLE_S.

        The state and /clock counts are the subscriptions this node's writers have matched, and the
        valve count the writers this node's reader has matched (not the graph's view): a volatile
        sample sent before both sides of a writer-reader pair have matched can be lost, and in lockstep
        a current is never sent twice (a second answer would be taken for the next sample).
        """
        ready = ((self.recorder_ready or not self.p["wait_for_recorder"])
                 and (self.answers.complete() or not self.p["wait_for_answers"])
                 and self.pub_state.get_subscription_count() >= int(self.p["min_state_subscribers"])
                 and (self.pub_clock is None
                      or self.pub_clock.get_subscription_count() >= int(self.p["min_clock_subscribers"]))
                 and (not self.p["wait_for_recorder"] or self.pub_applied.get_subscription_count() >= 1)
                 and self.valve_writers() >= 1 and self.count_publishers(TOPIC_DHAT) >= 1
                 and self.count_publishers(TOPIC_REF) >= 1)
        if not ready:
            self.ready_since = None
            return False
        if self.ready_since is None:
            self.ready_since = now
        if now - self.ready_since < START_SETTLE_S:
            return False
        self.started = True
        self.t_wall_start = time.monotonic()
        self.get_logger().info("graph ready, starting")  # tools.graph.PLANT_STARTED waits for this line
        return True

    # --- lockstep -----------------------------------------------------------------------------
    def lockstep_supervise(self) -> None:
        now = time.monotonic()
        if not self.started:
            if not self.graph_ready(now):
                return
            self.waiting_since = now
            self.publish_sample()
        elif not self.done and now - self.waiting_since > LOCKSTEP_RETRY_S:
            self.counts["retries"] += 1
            self.get_logger().warning(f"lockstep: no valve current for t = {self.k * self.dt:.3f} s; resending state")
            self.waiting_since = now
            self.publish_sample(retry=True)

    def on_valve(self, msg: Float64) -> None:
        now = self.k * self.dt  # lockstep: the guard runs on plant time
        if not self.guard.command(msg.data, now):
            self.counts["valve_rejected"] += 1
            return
        self.counts["valve_rx"] += 1
        if not self.started or self.done:
            return
        t0 = time.perf_counter()
        ua = self.guarded(now)  # lockstep: one command per period, never stale
        self.plant.advance(ua, self.dt)
        self.k += 1
        if self.n_end is not None and self.k > self.n_end:
            self.publish_applied(ua)
            self.finish()
            return
        self.waiting_since = time.monotonic()
        self.publish_sample()  # the next period starts before the bookkeeping of this one
        self.publish_applied(ua)
        self.stats.tick(self.k * self.dt, time.perf_counter() - t0)
        if self.k % int(self.p["rate_hz"]) == 0:
            self.publish_diagnostics()

    # --- realtime -----------------------------------------------------------------------------
    def pump(self) -> bool:
        """Composed: take and apply the valve currents queued now (lockstep: the next period starts); True if any."""
        return self.sub_valve.take_all() > 0

    def serve_valve(self, timeout: float) -> bool:
        """Between two steps (runner.run's `serve_inputs`): wait up to `timeout` for valve commands, take
        them; True if there were any."""
        return self.inputs.wait((self.sub_valve,), timeout) and self.sub_valve.take_all() > 0

    def on_valve_realtime(self, msg: Float64, info: dict) -> None:
        """A command counts from when the controller sent it (DDS source timestamp, shared system clock),
        not from when this loop got to it: after a stall of this process, commands queued before the
        controller stopped must not re-arm the watchdog they already let trip. A non-finite command is
        counted rejected whatever its age (the count of bad inputs must not depend on this loop's timing)."""
        now = time.monotonic()
        t_sent = min(now, (info["source_timestamp"] - self.clock_offset_ns) * 1e-9)  # a clock step: never future
        if now - t_sent > self.guard.limits.watchdog_timeout and math.isfinite(msg.data):
            self.counts["valve_stale"] += 1  # older than the watchdog allows: not a fresh command
            return
        if self.started:
            self.advance_to(now)  # the old current, as the driver held it, up to now; the new one from now on
        if not self.guard.command(msg.data, t_sent):
            self.counts["valve_rejected"] += 1
            return
        self.counts["valve_rx"] += 1
        if not self.started:
            return
        self.latency.add(now - self.t_state_pub)
        self.t_cmd = t_sent
        self.set_applied(self.guarded(now))

    def advance_to(self, t: float) -> None:
        """Integrate the plant from its last instant to monotonic time t with the held current, which the
        driver's watchdog ends watchdog_timeout after the last command even if this process stalled (the
        physics goes on: the last current held over a 5 s stall of this process drove the piston into its stroke
        limit)."""
        if self.t_plant is None:
            self.t_plant = t
            return
        for u, dt in self.guard.hold_segments(self.u_applied, self.t_plant, t):
            self.plant.advance(u, dt, max(1, math.ceil(dt / self.h_max)))
        self.t_plant = max(self.t_plant, t)

    def set_applied(self, ua: float) -> None:
        self.u_applied = ua
        self.publish_applied(ua)

    def realtime_step(self, now: float) -> None:
        if not self.started:  # wait for the graph (polled every GRAPH_POLL_S), then start from rest
            if self.k_wait % max(1, int(GRAPH_POLL_S / self.dt)) == 0:
                self.graph_ready(now)
            self.k_wait += 1
            return
        t0 = time.perf_counter()
        t_prev, self.t_step = self.t_step, now
        self.advance_to(now)
        was_tripped = self.wd_tripped
        ua = self.guarded(now)  # watchdog and stroke limit, every period
        # (compared with the previous step's view: a command taken between steps re-arms the guard itself)
        self.wd_tripped = self.guard.watchdog_active
        if self.wd_tripped and not was_tripped:
            self.watchdog_reaction_s, self.watchdog_reaction_step_s = now - self.t_cmd, now - t_prev
            self.reactions.add(self.watchdog_reaction_s)
            self.event("warning", f"watchdog: no valve command for {1e3 * self.watchdog_reaction_s:.1f} ms;"
                                  " applying 0 mA")
        elif was_tripped and not self.wd_tripped:
            self.event("info", "watchdog: valve commands resumed")
        if self.guard.watchdog_active or ua != self.u_applied:
            self.set_applied(ua)
        self.publish_sample()
        self.t_state_pub = time.monotonic()
        self.k += 1
        self.stats.tick(now, time.perf_counter() - t0)
        if self.n_end is not None and self.k > self.n_end:
            self.finish()

    def finish(self) -> None:
        if not self.done:
            self.loop_wall_s = time.monotonic() - self.t_wall_start
            self.get_logger().info(f"plant: reached t = {self.k * self.dt:.3f} s")
            self.done = True

    def on_shutdown(self) -> None:
        write_summary(self.p["summary_path"], {"node": "plant_node", "published": {
            TOPIC_STATE: self.counts["state"], "/clock": self.counts["clock"],
            TOPIC_APPLIED: self.counts["applied"]},
            "counts": {**self.counts, "watchdog_trips": self.guard.counts["watchdog_trips"]},
            "loop": self.stats.summary(lifetime=True), "fault": self.fault,
            "latency": {} if self.lockstep else self.latency.summary("latency", lifetime=True),
            "watchdog_reaction_ms": math.nan if self.lockstep else 1e3 * self.watchdog_reaction_s,
            "watchdog_reaction": {} if self.lockstep else self.reactions.summary("watchdog_reaction", lifetime=True),
            "sim_time_s": self.k * self.dt, "loop_wall_s": self.loop_wall_s})


def guard_limits(p: dict) -> GuardLimits:
    return GuardLimits(watchdog_timeout=float(p["watchdog_timeout"]), current_limit=float(p["current_limit"]),
                       stroke_limit=float(p["stroke_limit"]))


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(PlantNode, args))


if __name__ == "__main__":
    main()
