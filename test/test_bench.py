"""./eha.sh bench runs end to end and reports every figure the issue names, each with its sample count.

The values themselves are measurements of a shared machine and are not asserted here (see docs/performance.md).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from eha_control.config import load_params

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

REPO = Path(__file__).resolve().parent.parent
KEYS = ("step_us_median", "plant_rtf", "period_p99_ms", "bare_period_p99_ms", "naive_timer_period_p99_ms",
        "latency_p99_ms", "lockstep_rtf", "recorder_lost", "composed_latency_p99_ms", "composed_controller_rate_hz",
        "composed_lockstep_rtf", "lockstep_bit_exact")
# A stop's reaction exists only if the watching node's loop ran while the other was stopped (30 ms): on a
# starved machine it may not have, and the figure's count says so
REACTIONS = ("watchdog_reaction_p99_ms", "stale_reaction_p99_ms")
# The timeout each reaction is measured against (config/eha.yaml, the bench's default parameters)
TIMEOUTS = {"watchdog_reaction_p99_ms": ("plant_node", "watchdog_timeout"),
            "stale_reaction_p99_ms": ("controller_node", "state_timeout")}
KILLS = "chain_kill_zero_p99_ms"  # the killed chain on CAN: measured where a network namespace can be made (root)


def reaction_problem(res: dict, key: str, timeout_ms: float) -> str:
    """What is wrong with a fault-reaction figure ('' if nothing): its count is a whole number of
    reactions; none gives NaN, some give a finite p99 that is not below the timeout: a node notices a
    silent input only once it is older than the timeout (the watchdog trips, the state goes stale past
    it), and each reaction is measured from the input's last sample, so no reaction can be shorter."""
    n, v = res[f"{key}_n"], res[key]
    if not (n >= 0 and n == int(n)):
        return f"{key}: count {n} is not a whole number of reactions"
    if n == 0:
        return "" if math.isnan(v) else f"{key}: {v} ms from no reactions"
    if not math.isfinite(v) or v < timeout_ms:
        return f"{key}: p99 {v} ms over {n} reactions, below the {timeout_ms} ms timeout or not finite"
    return ""


@pytest.mark.parametrize("n, v, ok", [(0, math.nan, True), (20, 6.5, True), (2, 6.0, True), (-1, math.nan, False),
                                      (1.5, 6.5, False), (0, 6.5, False), (3, math.nan, False),
                                      (3, 5.9, False)])
def test_reaction_figure_check(n: float, v: float, ok: bool) -> None:
    """The check above on good and broken figures (6 ms timeout; 6.5 ms over 20 measured, docs/performance.md)."""
    assert (reaction_problem({"r": v, "r_n": n}, "r", 6.0) == "") == ok


def test_bench_writes_every_figure_with_its_sample_count(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "eha_control.tools.cli", "bench", "--json", str(out), "--duration", "1",
                        "--lockstep-duration", "0.5", "--faults", "2", "--rounds", "1", "--can-kills", "1",
                        "--can-ab", "1", "--can-ab-duration", "4"],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
    res = json.loads(out.read_text())
    for key in KEYS:
        assert key in res and math.isfinite(res[key]), key
        assert res[f"{key}_n"] > 0, f"{key} has no sample count"
    params = load_params()
    for key in REACTIONS:
        node, name = TIMEOUTS[key]
        problem = reaction_problem(res, key, 1e3 * float(params[node][name]))
        assert not problem, problem
    killed = (res[f"{KILLS}_n"] == 1 and math.isfinite(res[KILLS])) or (res[f"{KILLS}_n"] == 0 and
                                                                         "chain_kill_skipped" in res)
    assert killed, (res.get(KILLS), res.get("chain_kill_unsafe"), r.stderr[-2000:])
    assert res["lockstep_bit_exact"] == 1.0  # the composed chain computes what the separate nodes compute
    if "can_ab_skipped" not in res:  # one round of the CAN A/B: every run's figures, the machine probe beside
        runs = json.loads(out.with_name("can_ab.json").read_text())
        assert [r["case"] for r in runs] == ["4", "pi"]
        for r in runs:
            assert r["rate_hz"] > 0 and math.isfinite(r["rms_mm"]) and r["bare_late_periods"] >= 0
            assert set(r["cpu_loop"]) >= {"chain_node", "rig_emulator"}
            # the CAN I/O child is a process of its own only without chain_io
            assert ("can_io" in r["cpu_loop"]) == (not params["can_bridge_node"]["chain_io"])
        assert res["can_ab_case4_runs"] == res["can_ab_casepi_runs"] == 1
    md = out.with_suffix(".md").read_text()
    assert all(key in md for key in KEYS + REACTIONS) and "| figure | value | samples | target | met |" in md
