"""controller_node: the tracking law on the latest state, d_hat and reference -> /eha/valve_current.

The three inputs are polled subscriptions (`nodes/polled.py`): no executor wakes the node for
them. Lockstep: one current per state sample, computed once the state, d_hat and reference of
that sample have all arrived; the node waits for d_hat (published after the state it answers)
and takes the state with it. Realtime: an absolute-deadline loop at rate_hz, phase-locked to
sample_delay after the plant's sample instants, takes whatever arrived at each deadline and uses
the latest samples; a state older than state_timeout commands 0 mA and is reported; non-finite
inputs are rejected and counted.

Gains: with derive_damping the damping gains Kd3, Kd2 are designed for the model at start and on every
live change (`control/design.py`). Lockstep designs in the parameter callback (simulation time waits);
realtime hands the design to a worker process and keeps the running model and gains until it is done,
then swaps both between two steps: the 1 kHz loop never waits for it. The flow-gain estimate
theta_hat goes out on /diagnostics with the state stamp it belongs to (`replay --rerun` reproduces it).
"""
from __future__ import annotations

import math
import multiprocessing
import time
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from eha_control.bag import cdr
from eha_control.bag.cdr_templates import Float64Cdr
from eha_control.control.controller import Gains, TrackingController
from eha_control.control.design import Design, controller_gains, least_damped_pole
from eha_control.control.reference import Ref, Trajectory, TrajectoryHistory
from eha_control.model.eha import EHAParams
from eha_control.nodes.answering import AnsweringNode
from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.executor import SERVICE_PERIOD_S
from eha_control.nodes.logs import EventLog
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS
from eha_control.nodes.runner import run
from eha_control.param_specs import CONTROLLER
from eha_control.rt.loop import DeadlineLoop, background_process
from eha_control.rt.stats import LoopStats, Samples
from eha_control.stamps import finite, state_values
from eha_control.topics import TOPIC_DHAT, TOPIC_REF, TOPIC_STATE, TOPIC_VALVE

PHASE_GAIN = 0.05  # phase-lock filter gain per sample (time constant 20 samples) [-]
PHASE_SNAP = 0.25  # phase errors above this fraction of a period ... [-]
PHASE_PERSIST = 20  # ... for this many samples in a row are corrected at once (the plant's grid moved) [-]
FAST_POLE = 100.0  # the design log line's least-damped pole is the slowest-decaying one faster than this [1/s]


def design_line(d: Design | None, gains: Gains) -> str:
    """One log line: the damping gains in use and, when designed, the band and the slowest fast pole."""
    if d is None:
        return f"damping gains as given: Kd3 {gains.Kd3:g} 1/s, Kd2 {gains.Kd2:g}"
    worst = least_damped_pole(d.poles, FAST_POLE)
    masses = [f for f, _ in d.plants]
    return (f"damping gains designed for the model: Kd3 {gains.Kd3:g} 1/s, Kd2 {gains.Kd2:g}; stable for plant "
            f"mass x{min(masses):.2f}..x{max(masses):.2f} and theta_hat {gains.theta_min:g}..{gains.theta_max:g}; "
            f"least-damped fast pole {worst.real:.1f}{worst.imag:+.1f}j 1/s")


class ControllerNode(AnsweringNode):
    ready_role = "controller"

    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node, which steps it right after each state's d_hat (no deadline loop
        of its own, no phase lock) and sets the scheduling."""
        super().__init__("controller_node", CONTROLLER, composed)
        model, gains, design = controller_gains(self.p, self.dt)  # ValueError: run() says it in one line
        self.ctl = TrackingController(model, gains, self.dt)
        self.get_logger().info(design_line(design, gains))
        self.pool: ProcessPoolExecutor | None = None  # realtime live re-design (created on first use)
        self.pending: Future | None = None  # a design under way: (model, gains, design) when done
        # Latest samples: (stamp_ns, values, monotonic receive time), swapped whole.
        self.state: tuple[int, tuple[float, float, float], float] | None = None
        self.dhat: tuple[int, float] | None = None
        self.refs = TrajectoryHistory(float(self.p["reference_history"]))  # the latest trajectory and those before
        self.last_done_ns = -1
        self.u_cdr = Float64Cdr()  # /eha/valve_current pre-serialized (no message object per period)
        self.counts = {"published": 0, "rejected_state": 0, "rejected_dhat": 0, "rejected_ref": 0,
                       "stale": 0, "gain_updates": 0, "saturated": 0, "resent_ignored": 0, "designs": 0,
                       "design_failures": 0}
        self.theta_stamp_ns = 0  # stamp of the state sample of the last step (theta_hat belongs to it)
        self.fault = ""
        self.stats = LoopStats(self.dt)
        self.pub = self.create_publisher(Float64, TOPIC_VALVE, EHA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.inputs = PolledInputs(self)  # runner.run destroys them with the node
        # state, d_hat and the reference as CDR bytes, read by eha_control.bag.cdr (no Python message objects)
        self.sub_state = self.inputs.add(JointState, TOPIC_STATE, EHA_QOS, self.on_state, raw=True)
        self.sub_dhat = self.inputs.add(WrenchStamped, TOPIC_DHAT, EHA_QOS, self.on_dhat, raw=True)
        self.sub_ref = self.inputs.add(JointTrajectory, TOPIC_REF, EHA_QOS, self.on_ref, raw=True)
        self.accept_live_changes(fixed=("rate_hz", "lockstep", "design_nice", "reference_history"))
        self.clock_offset_ns = time.time_ns() - time.monotonic_ns()  # system clock - monotonic [ns]
        if not self.lockstep:
            self.loop = DeadlineLoop(self.dt, self.realtime_step)  # runner.run drives it
            self.age = Samples()  # age of the state sample when the control step uses it [s]
            self.event = EventLog(self)
            self.stale_reaction_s = math.nan  # last sample of the stale input -> 0 mA, latest fault episode [s]
            # the loop period that ended at that episode's reacting step: the reaction is at most
            # state_timeout plus this for a stale state (the step before saw it fresh) [s]
            self.stale_reaction_step_s = math.nan
            self.reactions = Samples()  # stale_reaction_s of every fault episode [s]
            self.t_step = math.nan  # monotonic time of the last realtime step [s]
            self.stepped_ns = -1  # stamp of the state sample the last realtime step used [ns]
            self.schedule_realtime()
            self.create_timer(1.0, self.publish_diagnostics)

    def apply_params(self, new: dict) -> str | None:
        """Validate the whole gain set; swap it in one assignment, between two steps. With derive_damping
        the damping is designed for the new model first (realtime: in the worker, swapped when done)."""
        try:
            Gains.from_dict(new)  # a bad gain set is refused before any design starts
            EHAParams.from_dict({**new, "disturbance_enabled": False})
            if self.lockstep or not bool(new["derive_damping"]):
                self._swap(*controller_gains(new, self.dt))
                return None
        except (TypeError, ValueError) as exc:
            return str(exc)
        if self.pool is None:
            self.pool = ProcessPoolExecutor(1, multiprocessing.get_context("spawn"), initializer=background_process,
                                            initargs=(int(self.p["design_nice"]),))
        if self.pending is not None:
            self.pending.cancel()  # a newer change supersedes a design not yet started
        self.pending = self.pool.submit(controller_gains, dict(new), self.dt)
        self.get_logger().info("parameters accepted: designing the damping for the new model "
                               "(the running gains stay until it is done)")
        return None

    def _swap(self, model: EHAParams, gains: Gains, design: Design | None) -> None:
        self.ctl.model = model
        self.ctl.set_gains(gains)
        self.counts["gain_updates"] += 1
        self.counts["designs"] += int(design is not None)
        self.get_logger().info(f"gains updated; {design_line(design, gains)}")

    def take_design(self) -> None:
        """Realtime: a finished design is swapped in between two steps (a failed one keeps the gains)."""
        fut, self.pending = self.pending, None
        if fut is None:
            return
        try:
            self._swap(*fut.result())
        except Exception as exc:  # noqa: BLE001 - the design's ValueError or the worker's failure
            self.counts["design_failures"] += 1
            self.get_logger().error(f"damping design failed, the running gains stay: {exc}")

    # --- inputs (handlers of the polled subscriptions: message, DDS message info) ---------------
    def on_state(self, data: bytes, info: dict) -> None:
        t_ns, vals = state_values(data)
        if vals is None:
            self.counts["rejected_state"] += 1
            return
        x1, x2, f = vals
        if self.lockstep and t_ns <= self.last_done_ns:
            # The plant's resend of a sample already answered (after 0.5 s without a current): the
            # answer is on its way (reliable, matched both ways at the start gate), only late. A second
            # answer would reach the plant as the answer to its next sample: never answer twice.
            self.counts["resent_ignored"] += 1
            return
        t_rx = self.monotonic_of(info["received_timestamp"])  # reception [s, monotonic]
        self.state = (t_ns, (x1, x2, f / self.ctl.model.A), t_rx)
        if not self.lockstep and not self.composed:  # phase lock: the next deadline sample_delay after it
            # (filtered, snaps if far off)
            t_sample = self.monotonic_of(t_ns)
            self.loop.align(t_sample + float(self.p["sample_delay"]), PHASE_GAIN, PHASE_SNAP * self.dt, PHASE_PERSIST)

    def on_dhat(self, data: bytes, info: dict) -> None:
        try:
            t_ns, d = cdr.wrench_stamped_force_x(data)
        except cdr.CdrError:
            d = math.nan
        if not finite(d):
            self.counts["rejected_dhat"] += 1
            return
        self.dhat = (t_ns, d)

    def on_ref(self, data: bytes, info: dict) -> None:
        try:
            traj = Trajectory.from_points(*cdr.joint_trajectory(data), self.dt)
        except ValueError:  # cdr.CdrError included
            traj = None
        if traj is None or not finite(*traj.x, *traj.v, *traj.a):
            self.counts["rejected_ref"] += 1
            return
        self.refs.add(traj)

    # --- composed (chain_node) ------------------------------------------------------------------
    def pump(self) -> bool:
        """Lockstep: take what is queued and answer the sample if it is complete; True if anything was taken."""
        took = self.inputs.take_all() > 0
        self.lockstep_try()
        return took

    def step_on_state(self, now: float) -> bool:
        """Realtime: a control step when a state newer than the last step's is queued, or when none came
        for state_timeout (that step finds the state stale: 0 mA and the fault, as the node's own loop
        would); True if stepped. One step per sample: the step rate is the sample rate."""
        self.inputs.take_all()
        fresh = self.state is not None and self.state[0] > self.stepped_ns
        if not fresh and not now - self.t_step >= float(self.p["state_timeout"]):  # (t_step NaN: no step yet)
            return False
        self.realtime_step(now, taken=True)
        return True

    # --- lockstep -----------------------------------------------------------------------------
    def poll(self) -> None:
        """Lockstep: wait (at most SERVICE_PERIOD_S) for the input the pending sample lacks, take
        everything that arrived, and answer the sample once all three inputs are there.

        d_hat of sample k is published after the state k it answers, so the node waits for d_hat
        and usually finds the state already queued: one wake-up per period.
        """
        s, d = self.state, self.dhat
        if d is None or d[0] <= self.last_done_ns:
            need = self.sub_dhat
        elif s is None or s[0] != d[0]:
            need = self.sub_state
        else:
            need = self.sub_ref
        self.inputs.wait((need,), SERVICE_PERIOD_S)  # a timeout still takes: e.g. a retried state alone
        self.inputs.take_all()
        self.lockstep_try()

    def lockstep_try(self) -> None:
        s, d = self.state, self.dhat
        if s is None or d is None:
            return
        t = s[0]
        if t <= self.last_done_ns or d[0] != t:
            return
        r = self.ref_at(t)
        if r is None:  # the reference of this sample has not arrived yet
            return
        self.last_done_ns = t
        t0 = time.perf_counter()
        u = self.ctl.step(r, *s[1], d[1])
        self.theta_stamp_ns = t
        self.publish_u(u)
        self.stats.tick(t * 1e-9, time.perf_counter() - t0)
        if self.counts["published"] % int(self.p["rate_hz"]) == 0:
            self.publish_diagnostics()

    # --- realtime -----------------------------------------------------------------------------
    def realtime_step(self, now: float, taken: bool = False) -> None:
        """One control step on the latest samples (`taken`: the caller has just taken what was queued)."""
        t0 = time.perf_counter()
        t_prev, self.t_step = self.t_step, now
        if self.pending is not None and self.pending.done():
            self.take_design()
        if not taken:
            self.inputs.take_all()  # what arrived since the last deadline: the latest samples win
        s, d, r = self.state, self.dhat, self.refs.latest
        if s is None:  # nothing to control yet (the plant's watchdog holds its valve at 0 mA)
            return
        self.stepped_ns = s[0]
        self.age.add(now - self.monotonic_of(s[0]))
        ref = self.ref_at(s[0])  # the reference at the state's sample time (shared system clock)
        reason = self.stale_inputs(now, s, d, ref)
        if reason != self.fault:
            if reason:  # how long after its input's last sample the fault was noticed
                since = now - self.input_time(reason, s, d, r)
                if not self.fault:  # the valve goes to 0 mA now: the reaction of this fault episode
                    self.stale_reaction_s, self.stale_reaction_step_s = since, now - t_prev
                    self.reactions.add(since)
                # (a fault replacing another one changes nothing at the valve, which is at 0 mA already:
                # its input may have been lost long before, e.g. a DOB killed during a state stall)
                when = "no sample yet" if math.isnan(since) else f"{1e3 * since:.1f} ms after its last sample"
                self.event("warning", f"{reason}: commanding 0 mA ({when})")
            else:
                self.event("info", f"inputs fresh again ({self.fault} cleared): control resumed")
            self.fault = reason
        if reason:
            self.counts["stale"] += 1
            self.ctl.idle()  # no command from this sample: the flow-gain adaptation has nothing to learn
            u = 0.0
        else:
            assert ref is not None  # stale_inputs: no reference is a reason
            u = self.ctl.step(ref, *s[1], d[1] if d is not None else 0.0)
            self.theta_stamp_ns = s[0]
        self.publish_u(u)
        self.stats.tick(now, time.perf_counter() - t0)

    def ref_at(self, t_ns: int) -> Ref | None:
        """The reference at t_ns (None if no trajectory kept reaches it)."""
        return self.refs.sample(t_ns)

    def monotonic_of(self, t_ns: int) -> float:
        """A stamp on the shared system clock [ns] as a monotonic time [s]."""
        return (t_ns - self.clock_offset_ns) * 1e-9

    def input_time(self, reason: str, s: tuple, d: tuple | None, r: Trajectory | None) -> float:
        """Monotonic time of the last sample of the input that `reason` names [s]."""
        if reason == "state stale":
            return s[2]
        if reason == "state sampled too long ago":
            return self.monotonic_of(s[0])
        if reason == "d_hat stale":
            return math.nan if d is None else self.monotonic_of(d[0])
        return math.nan if r is None else self.monotonic_of(r.t_end_ns)

    def stale_inputs(self, now: float, s: tuple, d: tuple | None, ref: Ref | None) -> str:
        """Why the latest inputs cannot be used ('' when they can): older than state_timeout."""
        timeout = float(self.p["state_timeout"])
        if now - s[2] > timeout:
            return "state stale"
        # sampled longer ago than sample_age_limit (its stamp, the shared system clock), however promptly it was
        # handed on: a chain that stays that far behind commands from the past. A backlog it catches up on is
        # answered (the burst's last command, from the newest state, is what the valve keeps)
        if now - self.monotonic_of(s[0]) > float(self.p["sample_age_limit"]):
            return "state sampled too long ago"
        # d_hat is stale when it answers a sample older than the state by more than the timeout:
        # both are the plant's stamps, so no clock conversion enters the decision
        if self.ctl.gains.law == "comp" and (d is None or (s[0] - d[0]) * 1e-9 > timeout):
            return "d_hat stale"
        if ref is None:  # no trajectory reaches the state's time
            return "reference stale"
        return ""

    def publish_u(self, u: float) -> None:
        if not finite(u):  # never reaches the valve
            self.counts["rejected_state"] += 1
            u = 0.0
        self.pub.publish(self.u_cdr.serialize(u))
        self.counts["published"] += 1
        self.counts["saturated"] += int(self.ctl.saturated)

    def adaptation_values(self) -> dict[str, Any]:
        """theta_hat and i0_hat (repr: every bit) with the stamp of the state sample whose step produced them,
        the update counts, and the error and damping gains in use (a live change shows in the bag)."""
        f, g = self.ctl.flow, self.ctl.gains
        return {"theta_hat": repr(f.theta_hat), "i0_hat": repr(f.i0_hat), "theta_stamp_ns": str(self.theta_stamp_ns),
                "adapt": g.adapt,
                "adapt_updates": float(f.updates), "adapt_held": float(f.held), "Kd3": g.Kd3, "Kd2": g.Kd2,
                "K0": g.K0, "K1": g.K1, "K2": g.K2, "K3": g.K3}

    def publish_diagnostics(self) -> None:
        vals = {**self.stats.summary(), **{k: float(v) for k, v in self.counts.items()}, **self.adaptation_values()}
        if not self.lockstep:
            vals.update(self.age.summary("state_age"), missed_deadlines=float(self.loop.missed),
                        stale_reaction_ms=1e3 * self.stale_reaction_s,
                        stale_reaction_step_ms=1e3 * self.stale_reaction_step_s,
                        phase_snaps=float(self.loop.realigned))
        self.pub_diag.publish(diagnostics(self, "eha/controller", vals, 1 if self.fault else 0, self.fault or "ok"))

    def on_shutdown(self) -> None:
        loop = self.stats.summary(lifetime=True)
        if not self.lockstep:
            loop.update(self.age.summary("state_age", lifetime=True), missed_deadlines=float(self.loop.missed),
                        phase_snaps=float(self.loop.realigned),
                        **self.reactions.summary("stale_reaction", lifetime=True))
        write_summary(self.p["summary_path"], {
            "node": "controller_node",
            "published": {TOPIC_VALVE: self.counts["published"]},
            "counts": self.counts, "loop": loop, "adaptation": self.adaptation_values()})
        if self.pool is not None:  # a design still running is abandoned: the exit must not wait for it
            workers = list(getattr(self.pool, "_processes", {}).values())  # no public way before Python 3.14
            self.pool.shutdown(wait=False, cancel_futures=True)
            for w in workers:
                w.terminate()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(ControllerNode, args))


if __name__ == "__main__":
    main()
