"""Where a running graph is: `./eha.sh run` announces its ROS_DOMAIN_ID, tools in another shell find it.

Each run writes `<tmp>/eha_control-<uid>/graph-<pid>.json` while it runs (removed at its end). A tool
started without a ROS_DOMAIN_ID of the user's own takes the newest live run's domain.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

GIVEN_ENV = "EHA_DOMAIN_GIVEN"  # set by eha.sh when the caller set ROS_DOMAIN_ID themselves


def _dir() -> Path:
    return Path(tempfile.gettempdir()) / f"eha_control-{os.getuid()}"


def _own() -> Path:
    return _dir() / f"graph-{os.getpid()}.json"


def announce(bag: Path) -> None:
    """Record this process's graph (domain, bag); best effort: a read-only tmp only loses the lookup."""
    try:
        _dir().mkdir(mode=0o700, exist_ok=True)
        _own().write_text(json.dumps({"domain": os.environ.get("ROS_DOMAIN_ID", "0"), "pid": os.getpid(),
                                      "bag": str(bag)}))
    except OSError:
        pass


def withdraw() -> None:
    try:
        _own().unlink()
    except OSError:
        pass


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def running_graphs() -> list[dict]:
    """The live runs' records, newest first (records of dead runs are removed)."""
    found = []
    for f in _dir().glob("graph-*.json"):
        try:
            rec = json.loads(f.read_text())
            pid = int(rec["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if _alive(pid):
            found.append((f.stat().st_mtime, rec))
        else:
            f.unlink(missing_ok=True)
    return [rec for _, rec in sorted(found, key=lambda x: x[0], reverse=True)]


def use_running_graph() -> str:
    """Before rclpy.init: unless the user chose a ROS_DOMAIN_ID, take the newest running graph's.
    Returns a line saying which domain is used and why."""
    if os.environ.get(GIVEN_ENV):
        return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')} (yours)"
    graphs = running_graphs()
    if not graphs:
        return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')} (no ./eha.sh run is running; "
                "set ROS_DOMAIN_ID to reach another graph)")
    os.environ["ROS_DOMAIN_ID"] = str(graphs[0]["domain"])
    more = f"; {len(graphs) - 1} more running" if len(graphs) > 1 else ""
    return f"ROS_DOMAIN_ID={graphs[0]['domain']} (the run recording {graphs[0]['bag']}{more})"
