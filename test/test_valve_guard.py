"""The valve guard (canbus/valve_guard.py, pure): clamping, non-finite commands, the watchdog, the stroke
limit's latch and retract-only release, limit validation."""
from __future__ import annotations

import math

import pytest

from eha_control.canbus.valve_guard import GuardLimits, GuardStatus, ValveGuard

LIMITS = GuardLimits(watchdog_timeout=0.01, current_limit=10.0, stroke_limit=0.05)
G = GuardStatus


# ----- ValveGuard (pure) ------------------------------------------------------------------------
def test_guard_passes_clamps_and_rejects_non_finite() -> None:
    g = ValveGuard(LIMITS)
    assert g.applied(0.0, 0.0) == (0.0, G.NO_COMMAND)
    assert g.command(2.5, 0.0)
    assert g.applied(0.001, 0.0) == (2.5, G.OK)
    g.command(-30.0, 0.002)
    assert g.applied(0.002, 0.0) == (-10.0, G.CURRENT_LIMIT)
    for bad in (math.nan, math.inf, -math.inf):
        assert not g.command(bad, 0.003)
    assert g.applied(0.003, 0.0) == (-10.0, G.CURRENT_LIMIT)  # the last finite command still holds
    assert g.counts["rejected"] == 3 and g.counts["accepted"] == 2 and g.counts["limited"] == 2


def test_guard_watchdog_trips_once_and_recovers() -> None:
    g = ValveGuard(LIMITS)
    g.command(3.0, 0.0)
    assert g.applied(0.010, 0.0) == (3.0, G.OK)  # exactly the timeout: still fresh
    for t in (0.0101, 0.02, 0.5):
        assert g.applied(t, 0.0) == (0.0, G.WATCHDOG)
    assert g.watchdog_active and g.counts["watchdog_trips"] == 1
    g.command(math.nan, 0.6)  # a NaN does not feed the watchdog
    assert g.applied(0.6, 0.0) == (0.0, G.WATCHDOG)
    g.command(1.0, 0.7)
    assert g.applied(0.7, 0.0) == (1.0, G.OK) and not g.watchdog_active
    g.configure(GuardLimits(watchdog_timeout=1.0, current_limit=0.5))
    assert g.applied(1.5, 0.0) == (0.5, G.CURRENT_LIMIT)


def test_a_held_current_ends_at_the_watchdog_across_a_stall() -> None:
    """What the simulated driver applies between two instants of a process that may have stalled: the held
    current until the watchdog's expiry after the last command (0.01 s here), 0 mA after it."""
    g = ValveGuard(LIMITS)
    assert g.hold_segments(3.0, 0.0, 1.0) == [(0.0, 1.0)]  # no command yet
    g.command(3.0, 0.0)
    assert g.hold_segments(3.0, 0.002, 0.003) == [(3.0, 0.001)]  # inside the watchdog: held
    segs = g.hold_segments(3.0, 0.004, 5.2)  # a 5.2 s stall: 6 ms held, then 0 mA
    assert [u for u, _ in segs] == [3.0, 0.0] and math.isclose(segs[0][1], 0.006) and math.isclose(
        sum(d for _, d in segs), 5.196)
    assert g.hold_segments(3.0, 0.02, 0.03) == [(0.0, 0.03 - 0.02)]  # past it: 0 mA
    assert g.hold_segments(0.0, 0.004, 5.2) == [(0.0, 5.2 - 0.004)]
    assert g.hold_segments(3.0, 0.5, 0.5) == []


def test_guard_stroke_limit_latches_and_clears_retract_only() -> None:
    g = ValveGuard(LIMITS)
    g.command(4.0, 0.0)
    assert g.applied(0.0, 0.0499)[0] == 4.0
    assert g.applied(0.0, 0.0501) == (0.0, G.FAULT)
    assert "stroke limit" in g.fault and g.counts["faults"] == 1
    assert g.applied(0.0, 0.0) == (0.0, G.FAULT)  # latched: back inside is not enough
    g.command(4.0, 0.001)
    g.applied(0.001, 0.06)
    g.clear_fault()
    assert not g.fault
    assert g.applied(0.001, 0.06) == (0.0, G.RETRACT_ONLY)  # still outside: outward blocked
    g.command(-4.0, 0.002)
    assert g.applied(0.002, 0.06) == (-4.0, G.RETRACT_ONLY)  # inward passes
    assert g.applied(0.002, 0.04) == (-4.0, G.OK)  # inside again: normal
    assert g.applied(0.002, -0.06) == (0.0, G.FAULT)  # a new excursion latches again
    assert g.counts["faults"] == 2
    assert g.applied(0.002, math.nan) == (0.0, G.FAULT)
    h = ValveGuard(GuardLimits(0.01, 10.0, 0.05, stroke_hysteresis=0.002))
    h.command(1.0, 0.0)
    h.applied(0.0, 0.051)
    h.clear_fault()
    for x1 in (0.0499, 0.0501, 0.0485):  # ringing about the limit: no re-latch, outward still blocked
        assert h.applied(0.0, x1) == (0.0, G.RETRACT_ONLY)
    assert h.applied(0.0, 0.0479) == (1.0, G.OK) and h.applied(0.0, 0.0501) == (0.0, G.FAULT)


def test_guard_unknown_position_and_limits_validation() -> None:
    g = ValveGuard(LIMITS)
    g.command(1.0, 0.0)
    assert g.applied(0.0, None) == (0.0, G.NO_POSITION)
    assert ValveGuard(GuardLimits(0.01, 10.0, 0.0)).applied(0.0, None) == (0.0, G.NO_COMMAND)  # no stroke check
    for bad in ({"watchdog_timeout": 0.0, "current_limit": 1.0}, {"watchdog_timeout": 0.01, "current_limit": -1.0},
                {"watchdog_timeout": 0.01, "current_limit": math.nan}):
        with pytest.raises(ValueError):
            GuardLimits(**bad)
