"""Reference profiles: each derivative is the time derivative of the one before (central differences)."""
import math

import pytest

from eha_control.config import load_params
from eha_control.control.reference import Reference, shift

H = 1e-6  # [s] central-difference step; truncation error ~H^2 * (next derivative)


@pytest.mark.parametrize("profile", ["sine", "step", "chirp", "multisine", "ident"])
def test_derivatives_consistent(profile):
    ref = Reference.from_dict({**load_params()["reference_node"], "profile": profile})
    for t in (0.13, 0.55, 0.61, 1.7, 3.3):
        lo, hi, mid = ref(t - H), ref(t + H), ref(t)
        for i in range(3):
            fd = (hi[i] - lo[i]) / (2 * H)
            scale = max(abs(mid[i + 1]), 1e-3 * ref.amplitude)
            assert fd == pytest.approx(mid[i + 1], abs=1e-5 * scale + 1e-9), (profile, t, i)


def test_multisine_and_ident_are_their_sums_of_sines():
    """multisine: equal sines of amplitude/n; ident: ident_amplitudes at ident_freqs with Schroeder phases
    pi*i^2/n, shifted to start at 0 (each profile its own, not the other's); a sine at its own frequency."""
    p = load_params()["reference_node"]
    ms, ident = (Reference.from_dict({**p, "profile": v}) for v in ("multisine", "ident"))
    sine = Reference.from_dict({**p, "profile": "sine", "frequency": 2.5})  # not the paper's 1 Hz
    n, k = len(ms.multisine_freqs), len(ident.ident_freqs)
    for t in (0.13, 0.61, 1.7):
        want = sum(ms.amplitude / n * math.sin(2 * math.pi * f * t) for f in ms.multisine_freqs)
        assert ms(t)[0] == pytest.approx(want, abs=1e-15)
        want = sum(a * (math.sin(2 * math.pi * f * t + math.pi * i * i / k) - math.sin(math.pi * i * i / k))
                   for i, (f, a) in enumerate(zip(ident.ident_freqs, ident.ident_amplitudes)))
        assert ident(t)[0] == pytest.approx(want, abs=1e-15)
        assert sine(t)[0] == pytest.approx(sine.amplitude * math.sin(2 * math.pi * 2.5 * t), abs=1e-15)


def test_chirp_sweeps_linearly_from_f0_to_f1_then_holds_f1():
    """chirp: sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))) over the sweep T, then on at f1 from where it ended."""
    p = {**load_params()["reference_node"], "profile": "chirp"}
    ref = Reference.from_dict(p)
    f0, f1, T, a = float(p["chirp_f0"]), float(p["chirp_f1"]), float(p["chirp_T"]), ref.amplitude
    end = 2 * math.pi * (f0 * T + 0.5 * (f1 - f0) * T)  # the phase at the sweep's end [rad]
    for t in (0.13, 1.7, 3.3, 5.9, T + 0.37, T + 2.1):
        ph = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / T * t * t) if t <= T else end + 2 * math.pi * f1 * (t - T)
        assert ref(t)[0] == pytest.approx(a * math.sin(ph), abs=1e-12)


def test_step_rises_from_step_time_over_step_rise():
    """step: 0 until step_time, the amplitude from step_time + step_rise on, half of it midway (a symmetric
    smooth step)."""
    p = {**load_params()["reference_node"], "profile": "step"}
    ref = Reference.from_dict(p)
    t0, rise, a = float(p["step_time"]), float(p["step_rise"]), ref.amplitude
    assert ref(t0 - 1e-3) == (0.0, 0.0, 0.0, 0.0)
    assert ref(t0 + 0.5 * rise)[0] == pytest.approx(0.5 * a, rel=1e-12)
    assert ref(t0 + rise + 1e-3)[0] == pytest.approx(a, rel=1e-12)


def test_paper_sine_and_shift():
    ref = Reference.from_dict(load_params()["reference_node"])
    assert ref(0.25)[0] == pytest.approx(0.008)
    r = ref(0.1)
    assert shift(r, 0.0) is r
    assert shift(r, 1e-3)[0] == pytest.approx(ref(0.101)[0], abs=1e-12)


def test_shift_is_exact_on_a_cubic():
    """`shift` is the third-order Taylor step: exact, in all four of (x, v, a, j), for a cubic trajectory."""
    c0, c1, c2, c3 = 0.3, -2.0, 5.0, 7.0

    def cubic(t: float) -> tuple[float, float, float, float]:
        return (c0 + t * (c1 + t * (c2 + t * c3)), c1 + t * (2 * c2 + 3 * c3 * t), 2 * c2 + 6 * c3 * t, 6 * c3)

    for tau in (1e-3, 0.5e-3, -2e-3, 0.7):
        assert shift(cubic(0.2), tau) == pytest.approx(cubic(0.2 + tau), rel=1e-12, abs=1e-12)


def test_unknown_profile_rejected():
    with pytest.raises(ValueError):
        Reference(profile="square", amplitude=0.01)


def test_trajectory_samples_grid_points_exactly_and_refuses_outside():
    from types import SimpleNamespace as Ns

    from eha_control.control.reference import Trajectory, jerk_from_points

    dt = 1e-3
    ref = Reference.from_dict({**load_params()["reference_node"]})
    t0_ns = 2_000_000_000
    pts = [ref(t0_ns * 1e-9 + i * dt) for i in range(17)]

    def dur(i):
        return Ns(sec=0, nanosec=i * 1_000_000)

    msg = Ns(header=Ns(stamp=Ns(sec=2, nanosec=0)),
             points=[Ns(positions=[p[0]], velocities=[p[1]], accelerations=[p[2]], time_from_start=dur(i))
                     for i, p in enumerate(pts)])
    tr = Trajectory.from_msg(msg, dt)
    for i in (0, 7, 15):  # grid points: exactly what a 2-point message (t_i, t_i + dt) gives
        assert tr.sample(t0_ns + i * 1_000_000) == jerk_from_points(*pts[i][:3], pts[i + 1][2], dt)
    assert tr.sample(t0_ns - 1) is None and tr.sample(t0_ns + 16 * 1_000_000) is None  # last point: jerk only
    # half a period after point 3: Taylor from point 3 with the difference jerk, whose O(w dt) error
    # (w dt = 6e-3 at 1 Hz) is seen in a and j at the 1e-5 level
    between = tr.sample(t0_ns + 3_500_000)
    assert between == pytest.approx(ref(t0_ns * 1e-9 + 3.5e-3), rel=1e-5, abs=1e-9)
    msg.points[5].time_from_start = dur(6)
    msg.points[-1].time_from_start = Ns(sec=0, nanosec=17_000_000)  # not evenly spaced at dt
    with pytest.raises(ValueError):
        Trajectory.from_msg(msg, dt)


def test_history_serves_a_late_state_from_an_older_trajectory_and_forgets_after_keep():
    """A state answered late (a backlog after a stall) is older than the latest trajectory's start: the newest
    kept trajectory that reaches it answers, exactly as it would have on time; beyond `keep_s` it is gone (the
    controller then reports the reference stale). A resent message replaces the latest, not shifts it."""
    from eha_control.control.reference import Trajectory, TrajectoryHistory

    dt, period_ns, n = 1e-3, 10_000_000, 16  # as reference_node: one message per 10 ms, 16 points each
    ref = Reference.from_dict({**load_params()["reference_node"]})

    def traj(t0_ns: int) -> Trajectory:
        pts = [ref(t0_ns * 1e-9 + i * dt) for i in range(n)]
        return Trajectory(t0_ns, dt, [p[0] for p in pts], [p[1] for p in pts], [p[2] for p in pts])

    hist = TrajectoryHistory(keep_s=0.05)
    sent = [traj(1_000_000_000 + i * period_ns) for i in range(20)]
    for tr in sent:
        hist.add(tr)
    hist.add(traj(sent[-1].t0_ns))  # resent
    assert list(hist.older) == sent[13:19]  # the ones that end within keep_s before the latest starts
    late = sent[-1].t0_ns - 26_000_000  # 26 ms before the latest starts: in sent[16] (each spans 15 ms)
    assert hist.sample(late) == sent[16].sample(late) is not None
    assert hist.sample(sent[-1].t0_ns + 3_000_000) == sent[-1].sample(sent[-1].t0_ns + 3_000_000)
    assert hist.sample(sent[-1].t0_ns - 200_000_000) is None  # beyond keep_s
    assert hist.sample(sent[-1].t_end_ns) is None  # after the latest: stale, as before
    assert TrajectoryHistory(0.0).sample(0) is None
