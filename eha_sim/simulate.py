"""Closed-loop simulation without ROS: the paper's cases through the same core objects the nodes use."""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from eha_control.control.controller import TrackingController
from eha_control.control.design import controller_gains
from eha_control.control.observer import make_estimator
from eha_control.control.reference import Reference
from eha_control.model.eha import EHAParams
from eha_sim.plant import EHAPlant, RigEffects, SensorModel


@dataclass
class Trace:
    """Sampled closed-loop signals, one entry per control period."""

    t: list[float] = field(default_factory=list)  # [s]
    x1d: list[float] = field(default_factory=list)  # [m]
    v1d: list[float] = field(default_factory=list)  # [m/s]
    a1d: list[float] = field(default_factory=list)  # [m/s^2]
    x1: list[float] = field(default_factory=list)  # measured [m]
    x2: list[float] = field(default_factory=list)  # [m/s]
    x3: list[float] = field(default_factory=list)  # [Pa]
    force: list[float] = field(default_factory=list)  # A*x3 [N]
    d: list[float] = field(default_factory=list)  # true disturbance [N]
    d_hat: list[float] = field(default_factory=list)  # [N]
    u: list[float] = field(default_factory=list)  # commanded current [mA]
    theta_hat: list[float] = field(default_factory=list)  # flow-gain estimate after the step [-]
    i0_hat: list[float] = field(default_factory=list)  # null-bias estimate after the step [mA]


def simulate(params: dict[str, dict[str, Any]], duration: float,
             events: Sequence[tuple[float, dict[str, float]]] = (),
             velocity_bandwidth_hz: float | None = None, command_delay: float = 0.0) -> Trace:
    """Run plant + estimator + controller for `duration` seconds; returns the sampled trace.

    `events`: (time [s], {plant parameter: new value}) changes of the plant (its model parameters and rig
    effects) during the run (e.g. the supply pressure dropping); the controller and the DOB keep their model.
    `velocity_bandwidth_hz`: x2 from the CAN bridge's velocity estimator on the measured x1 at this
    bandwidth, as on the rig (default: the plant's velocity sensor). `command_delay` [s]: each sample's current
    reaches the valve this long after the sample (as over CAN; on the plant's substep grid), 0: at the sample."""
    pp, dp, cp, rp = (params[n] for n in ("plant_node", "dob_node", "controller_node", "reference_node"))
    rate = float(cp["rate_hz"])
    dt = 1.0 / rate
    truth = EHAParams.from_dict(pp)
    plant = EHAPlant(truth, int(pp["substeps"]), RigEffects.from_dict(pp))
    sensor = SensorModel.from_dict(pp)
    model, gains, _ = controller_gains(cp, dt)
    est = make_estimator(model, dp)
    ctl = TrackingController(model, gains, dt)
    ref = Reference.from_dict(rp)
    ilim = float(pp["current_limit"])
    vel = _velocity_estimator(velocity_bandwidth_hz, dt)
    tr = Trace()
    n = round(duration * rate)
    pending = sorted(events, key=lambda e: e[0])
    sub = int(pp["substeps"])
    q, n_early = divmod(round(command_delay / dt * sub), sub)  # whole periods, then substeps of the next one
    sent: deque[float] = deque([0.0] * (q + 1), maxlen=q + 2)  # the commands in flight, oldest first
    for i in range(n + 1):
        t = i * dt
        while pending and t >= pending[0][0] - 1e-12:
            change = pending.pop(0)[1]
            other = set(change) - set(EHAParams.__dataclass_fields__) - set(RigEffects.__dataclass_fields__)
            if other:
                raise ValueError(f"events: {', '.join(sorted(other))} cannot change during a run")
            model_change: dict[str, Any] = {k: v for k, v in change.items() if k in EHAParams.__dataclass_fields__}
            plant.p = replace(plant.p, **model_change)
            plant.rig = replace(plant.rig, **{k: v for k, v in change.items() if k in RigEffects.__dataclass_fields__})
        x1, x2, x3 = sensor.measure(*plant.state)
        x2 = vel.update(x1) if vel is not None else x2
        r = ref.sample(t, dt)
        d_hat = est.update(x1, x2, x3, dt)
        u = ctl.step(r, x1, x2, x3, d_hat)
        tr.t.append(t)
        tr.x1d.append(r[0])
        tr.v1d.append(r[1])
        tr.a1d.append(r[2])
        tr.x1.append(x1)
        tr.x2.append(x2)
        tr.x3.append(x3)
        tr.force.append(truth.A * x3)
        tr.d.append(plant.disturbance())
        tr.d_hat.append(d_hat)
        tr.u.append(u)
        tr.theta_hat.append(ctl.theta_hat)
        tr.i0_hat.append(ctl.i0_hat)
        if not (math.isfinite(plant.x1) and abs(plant.x1) < 1.0):
            break  # diverged: the trace ends here, metrics report it
        if i < n:
            sent.append(max(-ilim, min(ilim, u)))
            if n_early:  # the command before acts until this one arrives
                plant.advance(sent[-q - 2], n_early * dt / sub, n_early)
                plant.advance(sent[-q - 1], (sub - n_early) * dt / sub, sub - n_early)
            else:
                plant.advance(sent[-q - 1], dt)
    return tr


def _velocity_estimator(bandwidth_hz: float | None, dt: float) -> Any:
    """The CAN bridge's estimator of x2 from x1 sampled every dt, or None (bandwidth None)."""
    if bandwidth_hz is None:
        return None
    from eha_control.canbus.bridge import VelocityEstimator  # python-can: only when asked for

    return VelocityEstimator(float(bandwidth_hz), dt)


def metrics(tr: Trace, t0: float = 2.0, t1: float = 6.0, u_from: float = 0.5) -> dict[str, float]:
    """Tracking and estimation figures over [t0, t1] (max |u| from `u_from` on)."""
    idx = [i for i, t in enumerate(tr.t) if t0 <= t <= t1 + 1e-9]
    uidx = [i for i, t in enumerate(tr.t) if t >= u_from]
    if not idx:
        return {"stable": 0.0, "rms_err_mm": math.inf, "max_err_mm": math.inf}
    e = [tr.x1d[i] - tr.x1[i] for i in idx]
    dd = [tr.d[i] - tr.d_hat[i] for i in idx]
    d_rms = math.sqrt(sum(tr.d[i] ** 2 for i in idx) / len(idx))
    out = {
        "stable": float(tr.t[-1] >= t1 - 1e-9 and all(math.isfinite(v) for v in e)),
        "rms_err_mm": 1e3 * math.sqrt(sum(v * v for v in e) / len(e)),
        "max_err_mm": 1e3 * max(abs(v) for v in e),
        "max_abs_u_mA": max(abs(tr.u[i]) for i in uidx) if uidx else math.nan,
        "force_amp_N": max(abs(tr.force[i]) for i in idx),
        "d_rms_N": d_rms,
        "d_hat_err_rms_N": math.sqrt(sum(v * v for v in dd) / len(dd)),
    }
    out["d_hat_err_rel"] = out["d_hat_err_rms_N"] / d_rms if d_rms > 0 else math.nan
    return out
