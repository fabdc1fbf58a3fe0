"""Shared fixtures: every test that starts ROS nodes gets loopback-only DDS and its own domain."""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 80))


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


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS[0] = int(exitstatus)


def pytest_unconfigure(config):
    """Name any non-daemon thread still alive at the end (it would keep the process from exiting
    and hang CI), print its stack, and exit with the session's status instead of hanging."""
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
