"""Realtime scheduling: the FIFO threads of a node never hand FIFO on to a process they start."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

CHILD = "import os; print(os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))"
PARENT = f"""
import os, subprocess, sys
from eha_control.rt.loop import set_nice, set_realtime_priority
why = set_realtime_priority(1) or set_nice(-5)
if why:
    print("refused", why)
    raise SystemExit(0)
print("parent", os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK)
print("child", subprocess.run([sys.executable, "-c", {CHILD!r}], capture_output=True, text=True).stdout.strip())
"""


def test_a_process_started_by_a_fifo_node_runs_at_normal_scheduling():
    """The controller's design worker is such a process: it imported for a second at FIFO 10 beside the
    chain before its initializer lowered it (86 ms loop stalls, a recorder at FIFO 5 lost 3910 states)."""
    r = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("refused"):
        pytest.skip(f"needs root or CAP_SYS_NICE to set SCHED_FIFO (refused: {r.stdout.strip()[8:]})")
    lines = dict(line.split(" ", 1) for line in r.stdout.strip().splitlines())
    assert int(lines["parent"]) == os.SCHED_FIFO
    policy, nice = (int(x) for x in lines["child"].split())
    assert (policy, nice) == (os.SCHED_OTHER, 0)  # reset on fork: normal scheduling, nice 0


SPIN = """
import sys, time
from eha_control.rt.loop import DeadlineLoop, set_realtime_priority
why = set_realtime_priority(1, cpu_limit_s=0.3)
if why:
    print("refused", why, flush=True)
    raise SystemExit(0)
if sys.argv[1] == "loop":  # a deadline loop sleeps every period: never near the limit
    t_end = time.monotonic() + 1.0
    DeadlineLoop(1e-3, lambda now: None).run(ok=lambda: time.monotonic() < t_end)
    print("ran", flush=True)
else:
    print("spinning", flush=True)
    while True:
        pass
"""


@pytest.mark.parametrize("kind", ["loop", "spin"])
def test_a_fifo_thread_that_never_blocks_ends_its_process(kind):
    """RLIMIT_RTTIME: a FIFO thread spinning past the limit without blocking is ended by SIGXCPU (a node's
    loop blocks every period; its valve watchdog covers the end), while a deadline loop runs on."""
    import signal

    r = subprocess.run([sys.executable, "-c", SPIN, kind], capture_output=True, text=True, timeout=60)
    if r.stdout.startswith("refused"):
        pytest.skip(f"needs root or CAP_SYS_NICE to set SCHED_FIFO (refused: {r.stdout.strip()[8:]})")
    if kind == "loop":
        assert r.returncode == 0 and r.stdout.strip() == "ran", r.stderr
    else:
        assert r.stdout.strip() == "spinning" and r.returncode == -signal.SIGXCPU, (r.returncode, r.stderr)
