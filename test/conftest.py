"""Shared fixtures: every test that starts ROS nodes gets loopback-only DDS and its own domain."""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 80))


_EXIT_STATUS = [0]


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
