"""can_ab's machine probes and their attribution of errors to host stalls (no CAN run, no ROS)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from eha_control.tools import can_ab


def test_a_sample_is_near_a_stall_from_a_period_before_it_to_the_recovery_after_it() -> None:
    t = 100.0 + 1e-3 * np.arange(1000)  # 1 s of 1 kHz samples
    near, n = can_ab.near_stalls(t, [[100.2, 5.0, 0]])  # 5 ms from 100.2 s
    first, last = np.nonzero(near)[0][[0, -1]]
    assert first == 199  # 100.199 s: one period before the stall's start
    assert last == 200 + 5 + round(1e3 * can_ab.STALL_RECOVERY_S)  # its end plus the recovery
    assert near.sum() == last - first + 1 and n == 1
    assert type(n) is int  # the run's figures are written as JSON (the bench's encoder knows no numpy types)


def test_stalls_outside_the_samples_mark_none_and_are_not_counted() -> None:
    t = 100.0 + 1e-3 * np.arange(100)
    near, n = can_ab.near_stalls(t, [[50.0, 3.0, 1], [101.0, 4.0, 0]])
    assert not near.any() and n == 0
    near, n = can_ab.near_stalls(t, [])
    assert not near.any() and n == 0


def test_machine_figures_merge_the_probes_and_the_emulators_stalls_in_time_order() -> None:
    probe = {"bare_late_periods": 3, "bare_late_max_ms": 4.5, "steal_s": 0.02, "stalls": [[10.5, 4.5], [11.0, 2.5]]}
    f = can_ab.machine_figures(json.dumps(probe), [[10.7, 2.1]])
    assert f["bare_late_periods"] == 3 and f["bare_late_max_ms"] == 4.5 and f["steal_s"] == 0.02
    assert f["host_stalls"] == [[10.5, 4.5, can_ab.PROBE], [10.7, 2.1, can_ab.EMULATOR], [11.0, 2.5, can_ab.PROBE]]
    assert "stalls" not in f


def test_the_bare_probe_reports_its_figures_on_a_cpu() -> None:
    # a process of its own, as beside a run (it pins itself); priority 0: no SCHED_FIFO asked for here
    cmd = [sys.executable, "-m", "eha_control.tools.can_ab", "--probe", "0.05", "--probe-priority", "0",
           "--probe-cpu", str(min(os.sched_getaffinity(0)))]
    r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=60).stdout)
    assert set(r) == {"bare_late_periods", "bare_late_max_ms", "steal_s", "stalls"}
    assert 0 <= r["bare_late_periods"] <= 50 and all(ms > can_ab.STALL_MS for _t, ms in r["stalls"])
