"""dob_node: the disturbance estimate d_hat on every state sample (DOB (8)-(9) or Friedland (36)).

The state is a polled subscription (`nodes/polled.py`): the node waits for it and takes everything
queued. Every sample updates the estimator, in order (it integrates over them); lockstep answers
each one, realtime publishes only the newest d_hat of what was queued (`superseded` counts the
rest). A DOB that fell behind (starved of CPU for tens of ms on a loaded machine) then catches up
in one wake-up instead of publishing a backlog of answers to old samples, each one of which the
controller would judge stale (measured: docs/performance.md "Case 4 over CAN").
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from eha_control.bag.cdr_templates import WrenchStampedCdr
from eha_control.control.observer import NoEstimator, make_estimator
from eha_control.model.eha import EHAParams
from eha_control.nodes.answering import AnsweringNode
from eha_control.nodes.diagnostics import diagnostics, write_summary
from eha_control.nodes.executor import SERVICE_PERIOD_S
from eha_control.nodes.polled import PolledInputs
from eha_control.nodes.qos import EHA_QOS
from eha_control.nodes.runner import run
from eha_control.param_specs import DOB
from eha_control.rt.stats import LoopStats
from eha_control.stamps import state_values
from eha_control.topics import TOPIC_DHAT, TOPIC_STATE


class DobNode(AnsweringNode):
    ready_role = "dob"

    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node, which calls pump() right after each state and sets the scheduling."""
        super().__init__("dob_node", DOB, composed)
        self.model = EHAParams.from_dict({**self.p, "disturbance_enabled": False})
        self.est = make_estimator(self.model, self.p)
        self.last_ns = -1
        self.counts = {"published": 0, "answered": 0, "superseded": 0, "rejected": 0, "duplicates": 0}
        self.stats = LoopStats(self.dt)
        self.pub = self.create_publisher(WrenchStamped, TOPIC_DHAT, EHA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # polled, raw: the state's CDR bytes, read by eha_control.bag.cdr (no Python message object per sample)
        self.inputs = PolledInputs(self)  # runner.run destroys them with the node
        self.sub_state = self.inputs.add(JointState, TOPIC_STATE, EHA_QOS, self.on_state, raw=True)
        self.pending = b""  # realtime: the newest d_hat of this batch, not yet published
        self.accept_live_changes(fixed=("rate_hz", "lockstep", "estimator"))
        self.dhat_cdr = WrenchStampedCdr("piston")  # /eha/disturbance_estimate as ready CDR bytes
        self.last_msg = b""  # the last d_hat sent (a lockstep retry resends it)
        self.schedule_realtime()

    def apply_params(self, new: dict) -> str | None:
        try:
            model = EHAParams.from_dict({**new, "disturbance_enabled": False})
            est = make_estimator(model, new)
        except (TypeError, ValueError) as exc:
            return str(exc)
        # Keep the observer state, change the gains (and model) atomically.
        for name in ("KP", "KI", "Ka", "mu"):
            if hasattr(est, name):
                setattr(self.est, name, getattr(est, name))
        if not isinstance(self.est, NoEstimator):  # d_hat = 0 has no model
            self.est.model = model
        self.model = model
        return None

    def poll(self) -> None:
        """Wait (at most SERVICE_PERIOD_S) for states; answer all that are queued."""
        if self.inputs.wait((self.sub_state,), SERVICE_PERIOD_S):
            self.pump()

    def pump(self) -> bool:
        """Answer every state queued now (realtime: publish the newest d_hat); True if there was one."""
        took = self.sub_state.take_all() > 0
        if self.pending:
            self.publish(self.pending)
            self.pending = b""
        return took

    def publish(self, msg: bytes) -> None:
        self.pub.publish(msg)
        self.counts["published"] += 1

    def on_state(self, data: bytes, _info: dict) -> None:
        t_ns, vals = state_values(data)
        if vals is None:  # malformed, a field missing or non-finite: never answered
            self.counts["rejected"] += 1
            return
        if t_ns <= self.last_ns:
            self.counts["duplicates"] += 1
            if t_ns == self.last_ns and self.lockstep:  # the plant's retry: a d_hat may have been lost
                self.publish(self.last_msg)
            return
        x1, x2, f = vals
        t0 = time.perf_counter()
        dt = self.dt
        if not self.lockstep and self.last_ns >= 0:
            meas = (t_ns - self.last_ns) * 1e-9
            dt = meas if 0.0 < meas < 10.0 * self.dt else self.dt
        self.last_ns = t_ns
        d_hat = self.est.update(x1, x2, f / self.model.A, dt)
        self.last_msg = self.dhat_cdr.serialize(t_ns, d_hat)
        if self.lockstep:
            self.publish(self.last_msg)
        else:  # the newest of the batch is published by poll()
            self.counts["superseded"] += bool(self.pending)
            self.pending = self.last_msg
        self.counts["answered"] += 1
        self.stats.tick(t_ns * 1e-9, time.perf_counter() - t0)
        if self.counts["answered"] % int(self.p["rate_hz"]) == 0:
            self.pub_diag.publish(diagnostics(self, "eha/dob", {**self.stats.summary(), **self.counts}))

    def on_shutdown(self) -> None:
        write_summary(self.p["summary_path"], {"node": "dob_node", "published": {TOPIC_DHAT: self.counts["published"]},
                                               "counts": self.counts, "loop": self.stats.summary(lifetime=True)})


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(DobNode, args))


if __name__ == "__main__":
    main()
