"""can_bridge_node: the EHA rig on a CAN bus in place of plant_node (realtime only).

A thin ROS layer over `eha_control.canbus.bridge.CanBridge`, which runs in a child process of its own
(`io_process`, see `eha_control.canbus.io`; in this process for the in-process `virtual` bus; composed with
`chain_io`, in the chain's own 1 kHz thread, `CanBridge.run_answering`): opens a
python-can bus from parameters (interface, channel, bitrate), decodes the rig's sensor frames with
the DBC (`dbc_file`, signal names remapped by the `dbc_*` parameters) into /eha/state per ENCODER
frame, and sends /eha/valve_current through the `ValveGuard` (watchdog, current limit, stroke-limit
stop) as VALVE_CMD frames on a 1 kHz deadline loop; publishes /eha/applied_current, /diagnostics at
1 Hz, and a JSON summary at shutdown. `~/clear_fault` (std_srvs/Trigger) clears a latched stop.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from eha_control.bag import cdr
from eha_control.bag.cdr_templates import Float64Cdr, JointStateCdr
from eha_control.canbus.bridge import BridgeConfig, CanBridge, StateSample
from eha_control.canbus.codec import DEFAULT_NAMES, DriverState, RigCodec
from eha_control.canbus.io import ChildProcessIo, InlineIo, InProcessIo
from eha_control.canbus.valve_guard import GuardLimits, GuardStatus
from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.executor import SERVICE_PERIOD_S
from eha_control.nodes.logs import log_at
from eha_control.nodes.params import declare_params, make_param_callback
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS, LATCHED_QOS
from eha_control.nodes.ready import ReadyRoles
from eha_control.nodes.runner import run
from eha_control.param_specs import CAN_BRIDGE, CAN_NAME_PREFIX
from eha_control.topics import TOPIC_APPLIED, TOPIC_DHAT, TOPIC_RECORDER_READY, TOPIC_REF, TOPIC_STATE, TOPIC_VALVE

# Parameters that may change at run time (the valve guard); everything else is fixed at start.
LIVE = ("watchdog_timeout", "current_limit", "stroke_limit", "stroke_hysteresis")
DIAG_PERIOD_S = 1.0
Callback = Callable[..., None]  # what the CAN I/O calls with a state, an applied current or a log line
DONE_CHECK_S = 0.05
GATE_POLL_S = 0.05  # start-gate check period [s]
START_SETTLE_S = 0.5  # the graph complete this long before the first /eha/state (as plant_node) [s]


def signal_names(p: dict[str, Any]) -> dict[str, str | None]:
    """RigCodec name map from the dbc_* parameters ('' = not present in this DBC)."""
    return {k: (p[CAN_NAME_PREFIX + k] or None) for k in DEFAULT_NAMES}


def guard_limits(p: dict[str, Any]) -> GuardLimits:
    return GuardLimits(float(p["watchdog_timeout"]), float(p["current_limit"]), float(p["stroke_limit"]),
                       float(p["stroke_hysteresis"]))


def bus_kwargs(p: dict[str, Any]) -> dict[str, Any]:
    """can.Bus(**kwargs) of the configured bus (opened again after a bus-off)."""
    return {"interface": p["interface"], "channel": p["channel"], "bitrate": int(p["bitrate"])}


class CanBridgeNode(Node):
    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node, which takes the valve currents right after its controller's step
        (pump()) instead of this node's poll()."""
        super().__init__("can_bridge_node")
        self.p = declare_params(self, CAN_BRIDGE, "can_bridge_node")
        if bool(self.p["lockstep"]):
            raise ValueError("can_bridge_node runs in real time only: set lockstep:=false")
        self.A = float(self.p["A"])
        self.done = False
        self.exit_code = 0
        self.counts = {"state": 0, "applied": 0, "valve_rx": 0, "valve_rejected": 0, "state_before_start": 0,
                       "applied_before_start": 0}
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.t_wall_first: float | None = None
        # /eha/state and /eha/applied_current go out as pre-serialized CDR (fields patched per message):
        # no Python -> C message conversion per publish (measured: docs/performance.md "Case 4 over CAN").
        self.state_cdr = JointStateCdr("piston")
        self.applied_cdr = Float64Cdr()
        self.msg_lock = threading.Lock()
        self.pub_state = self.create_publisher(JointState, TOPIC_STATE, EHA_QOS)
        self.pub_applied = self.create_publisher(Float64, TOPIC_APPLIED, EHA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        codec = RigCodec(self.p["dbc_file"] or None, signal_names(self.p))  # checks the DBC and the map here
        cfg, limits = BridgeConfig.from_dict(self.p), guard_limits(self.p)
        cb: dict[str, Callback] = dict(on_state=self.publish_state, on_applied=self.publish_applied, log=self.log)
        self.last_status = GuardStatus.NO_COMMAND
        self.io: InProcessIo | ChildProcessIo
        if composed and bool(self.p["chain_io"]):  # the chain's thread drives the bridge (take_over_bridge)
            self.io = InlineIo(bus_kwargs(self.p), codec, limits, cfg, **cb)
        elif bool(self.p["io_process"]) and self.p["interface"] != "virtual":
            self.io = ChildProcessIo(
                bus_kwargs(self.p), self.p["dbc_file"] or None, signal_names(self.p), limits, cfg,
                int(self.p["rt_priority"]), **cb)  # composed: the chain's thread takes over its records
        else:  # python-can's virtual bus exists only inside this process
            self.io = InProcessIo(bus_kwargs(self.p), codec, limits, cfg, **cb)
        # polled (nodes/polled.py): poll() waits for commands on this one subscription and forwards them
        # at once; no executor wake-up and no message object per command
        self.clock_offset_ns = time.time_ns() - time.monotonic_ns()  # system clock - monotonic [ns]
        self.inputs = PolledInputs(self)  # runner.run destroys them with the node
        self.sub_valve = self.inputs.add(Float64, TOPIC_VALVE, EHA_QOS, self.on_valve, raw=True)
        self.create_service(Trigger, "~/clear_fault", self.on_clear_fault)
        fixed = tuple(n for n in CAN_BRIDGE if n not in LIVE)
        self.add_on_set_parameters_callback(make_param_callback(self, CAN_BRIDGE, self.p, self.apply_params, fixed))
        self.create_timer(DIAG_PERIOD_S, self.publish_diagnostics)
        if float(self.p["duration"]) > 0.0:
            self.create_timer(DONE_CHECK_S, self.check_done)
        # why the CAN I/O child is gone while the node runs ("" = it runs); checked with the 1 Hz diagnostics and,
        # composed, when the pipe closes: no timer of its own, the composed chain serves one executor callback
        # per SERVICE_PERIOD_S and a 20 Hz timer here starved the reference's first-state subscription
        self.io_lost = ""
        # Start gate (as plant_node): /eha/state only once the graph and the recorder are up, so the
        # reference starts with the first recorded sample; the valve gets 0 mA frames meanwhile.
        self.started = False
        self.recorder_ready = False
        self.ready_since: float | None = None
        self.create_subscription(Bool, TOPIC_RECORDER_READY, self.on_recorder_ready, LATCHED_QOS)
        self.answers = ReadyRoles(self)  # DOB, controller and reference announce that they answer
        self.gate_timer = self.create_timer(GATE_POLL_S, self.check_gate)
        self.io.start()  # rt_priority applies to the I/O child only: FIFO here would starve this process' DDS threads
        where = ("child process" if isinstance(self.io, ChildProcessIo) else
                 "thread until the chain's thread takes it over" if isinstance(self.io, InlineIo) else "thread")
        self.get_logger().info(f"CAN bridge on {self.p['interface']}:{self.p['channel']} "
                               f"({codec.dbc_path.name}, I/O in a {where})")

    def log(self, level: str, text: str) -> None:
        log_at(self.get_logger(), level, text)

    def apply_params(self, new: dict) -> str | None:
        try:
            self.io.configure(guard_limits(new))
        except ValueError as exc:
            return str(exc)
        return None

    # --- data path (called on the bridge's rx / tx threads) ----------------------------------
    def _publish(self, pub: Any, msg: Any) -> bool:
        """Publish from a bridge thread; after the context has shut down (SIGINT) drop silently."""
        try:
            pub.publish(msg)
        except RuntimeError:  # rclpy RCLError: publisher's context is invalid
            if self.context.ok():
                raise
            return False
        return True

    def on_recorder_ready(self, msg: Bool) -> None:
        self.recorder_ready = bool(msg.data)

    def check_gate(self) -> None:
        now = time.monotonic()
        ready = ((self.recorder_ready or not self.p["wait_for_recorder"])
                 and (self.answers.complete() or not self.p["wait_for_answers"])
                 # matched by this node's writer (as plant_node): a volatile sample sent earlier is lost to that reader
                 and self.pub_state.get_subscription_count() >= int(self.p["min_state_subscribers"])
                 and (not self.p["wait_for_recorder"] or self.pub_applied.get_subscription_count() >= 1)
                 and (int(self.p["min_state_subscribers"]) == 0 or (
                     self.count_publishers(TOPIC_VALVE) >= 1 and self.count_publishers(TOPIC_DHAT) >= 1
                     and self.count_publishers(TOPIC_REF) >= 1)))
        if not ready:
            self.ready_since = None
            return
        self.ready_since = self.ready_since or now
        if now - self.ready_since >= START_SETTLE_S:
            self.started = True
            self.gate_timer.cancel()
            self.get_logger().info("graph ready: publishing /eha/state")

    def publish_state(self, s: StateSample) -> None:
        if not self.started:
            self.counts["state_before_start"] += 1
            return
        with self.msg_lock:
            data = self.state_cdr.serialize(s.stamp_ns, s.x1, s.x2, self.A * s.x3)
            if not self._publish(self.pub_state, data):
                return
        self.counts["state"] += 1
        now = time.monotonic()
        if self.t_first is None:
            self.t_first, self.t_wall_first = s.stamp_ns * 1e-9, now
        self.t_last = s.stamp_ns * 1e-9

    def publish_applied(self, u: float, status: GuardStatus) -> None:
        self.last_status = status
        if not self.started:  # recorded from the start gate on, as /eha/state (0 mA frames meanwhile)
            self.counts["applied_before_start"] += 1
            return
        with self.msg_lock:
            data = self.applied_cdr.serialize(u)
        if self._publish(self.pub_applied, data):
            self.counts["applied"] += 1

    def poll(self) -> None:
        """Wait (at most SERVICE_PERIOD_S) for valve commands and hand them to the I/O."""
        if self.inputs.wait((self.sub_valve,), SERVICE_PERIOD_S):
            self.sub_valve.take_all()

    def pump(self) -> bool:
        """Composed: hand the valve currents queued now to the I/O; True if there were any."""
        return self.sub_valve.take_all() > 0

    def take_over_io(self) -> int | None:
        """Composed, I/O in a child: from now on the caller takes its records (`drain_one`); the descriptor to
        wait on (None: the I/O publishes from a thread of its own, in-process bus)."""
        io = self.io
        if not isinstance(io, ChildProcessIo):
            return None
        io.take_over()
        return io.fileno()

    def take_over_bridge(self) -> CanBridge | None:
        """Composed with `chain_io`: the bridge, its I/O thread ended, for the chain's thread to drive
        (`CanBridge.run_answering`); None with another I/O."""
        return self.io.take_over() if isinstance(self.io, InlineIo) else None

    def drain_one(self) -> bool:
        """Composed: take one record from the I/O child (a state is published from here); True if one came."""
        io = self.io
        assert isinstance(io, ChildProcessIo)  # only after take_over_io, which takes over a child's records only
        if io.drain(1) > 0:
            return True
        if io.closed:  # the pipe's end: the child is gone (else check_io runs with the diagnostics)
            self.check_io()
        return False

    def check_io(self) -> None:
        """The CAN I/O child died (killed, crashed): nothing drives the valve any more, so the node stops with
        exit code 1 and says so once (the driver's own watchdog takes the valve to 0 mA)."""
        io = self.io
        if self.io_lost or not isinstance(io, ChildProcessIo) or not (io.closed or not io.proc.is_alive()):
            return
        if io.stopping:  # it stops on request (shutdown), not on its own
            return
        io.proc.join(timeout=0.1)
        self.io_lost = f"CAN I/O process exited (exit code {io.proc.exitcode}); no valve command reaches the rig"
        self.get_logger().error(f"{self.io_lost}: stopping (the valve driver's watchdog holds 0 mA)")
        self.exit_code = 1
        self.done = True

    def on_valve(self, data: bytes, info: dict) -> None:
        """A command, fresh from its DDS reception time (the guard's watchdog counts from there)."""
        try:
            u = cdr.float64(data)
        except cdr.CdrError:
            u = math.nan
        if self.io.command(u, (info["received_timestamp"] - self.clock_offset_ns) * 1e-9):
            self.counts["valve_rx"] += 1
        else:
            self.counts["valve_rejected"] += 1

    def on_clear_fault(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        had = self.io.snapshot().get("guard_fault") or "no latched fault"
        self.io.clear_fault()
        self.get_logger().warning(f"fault cleared by request ({had})")
        resp.success, resp.message = True, f"cleared: {had}"
        return resp

    def check_done(self) -> None:
        if self.t_wall_first is not None and time.monotonic() - self.t_wall_first >= float(self.p["duration"]):
            self.done = True

    # --- reporting ----------------------------------------------------------------------------
    def status(self, snap: dict[str, Any]) -> tuple[int, str]:
        """Diagnostic level and message: ERROR on a latched fault, WARN on watchdog/stale/bus down."""
        st = self.last_status
        if snap.get("guard_fault"):
            return 2, snap["guard_fault"]
        if snap.get("io_error"):
            return 2, snap["io_error"]
        if snap.get("io_process_alive") is False:
            return 2, "CAN I/O process exited"
        if snap.get("driver_state") == DriverState.FAULT:
            return 2, "valve driver reports FAULT"
        if not snap.get("bus_open", False):
            return 1, "CAN bus closed, reopening"
        if snap.get("sensor_stale", True):
            return 1, "no encoder frames"
        if st & (GuardStatus.WATCHDOG | GuardStatus.NO_COMMAND):
            return 1, "watchdog: no fresh valve command, 0 mA"
        return 0, "ok"

    def publish_diagnostics(self) -> None:
        self.check_io()
        snap = {**self.io.snapshot(), **{f"ros_{k}": v for k, v in self.counts.items()}}
        level, message = self.status(snap)
        self.pub_diag.publish(diagnostics(self, "eha/can_bridge", snap, level, message))

    def on_shutdown(self) -> None:
        snap = self.io.stop()
        loop = snap.pop("loop", {})
        final = not isinstance(self.io, ChildProcessIo) or self.io.got_final
        if not final:
            self.get_logger().error("CAN I/O process sent no final counters; the summary has its last 1 Hz ones")
        snap["final_counters"] = final
        snap["io_lost"] = self.io_lost
        if snap.get("io_error"):
            self.exit_code = 1  # the I/O stopped on its own: the run is not a clean one
        span = (self.t_last - self.t_first) if self.t_first is not None and self.t_last is not None else 0.0
        write_summary(self.p["summary_path"], {
            "node": "can_bridge_node",
            "published": {TOPIC_STATE: self.counts["state"], TOPIC_APPLIED: self.counts["applied"]},
            "counts": self.counts, "can": snap, "loop": loop,
            "frames": {"valve_sent": snap.get("valve_sent"),
                       "received": {k: snap.get(f"rx_{k}") for k in ("encoder", "pressures", "supply", "status")},
                       "lost": {k: snap.get(f"lost_{k}") for k in ("encoder", "pressures", "supply", "status")}},
            "fault": snap.get("guard_fault", "") or snap.get("io_error", ""), "sim_time_s": span, "loop_wall_s": span})


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(CanBridgeNode, args))


if __name__ == "__main__":
    main()
