"""Shared fixtures: every test that starts ROS nodes gets loopback-only DDS and its own domain.

`./eha.sh test` runs the suite in parallel processes (pytest-xdist); each process has a ROS domain of
its own, and the tests marked `realtime` (their modules set `pytestmark = pytest.mark.realtime`: the
fault, start-gate, CAN, bench and idle-state tests, whose nodes run in real time) all run in one of
them, one after another, so that no two realtime graphs share the cores.
"""
import os

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_base = int(os.environ.get("ROS_DOMAIN_ID") or 120 + os.getpid() % 80)
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # gw0, gw1, ...
os.environ["ROS_DOMAIN_ID"] = str(1 + (_base + 41 * int(_worker[2:] or 0)) % 230) if _worker else str(_base)


_EXIT_STATUS = [0]


def pytest_addoption(parser):
    parser.addoption("--timing", action="store_true",
                     help="run only the tests marked timing (rates, periods, latencies of this machine)")


def pytest_collection_modifyitems(config, items):
    """Timing tests measure the machine, not the code: left out unless --timing, which runs only them."""
    want = config.getoption("--timing")
    keep = [it for it in items if (it.get_closest_marker("timing") is not None) == want]
    if len(keep) != len(items):
        config.hook.pytest_deselected(items=[it for it in items if it not in keep])
        items[:] = keep
    for it in items:
        if it.get_closest_marker("realtime") is not None:
            it.add_marker(pytest.mark.xdist_group("realtime"))


def pytest_sessionfinish(exitstatus):
    _EXIT_STATUS[0] = int(exitstatus)


def pytest_unconfigure(config):
    """Name any non-daemon thread still alive at the end (it would keep the process from exiting
    and hang CI), print its stack, and exit with the run's status instead of hanging."""
    import sys
    import threading
    import traceback

    frames = sys._current_frames()
    stuck = [t for t in threading.enumerate()
             if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    for t in stuck:
        stack = "".join(traceback.format_stack(frames[t.ident])) if t.ident in frames else ""
        print(f"\nconftest: non-daemon thread {t.name!r} still alive at exit:\n{stack}", file=sys.stderr)
    if stuck:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[0] or 1)
