"""The kernel filter that drops a udp_multicast sender's own frames (canbus/udp_filter.py): the pinned
python-can's layout, and real buses inside a private network namespace (root; skipped otherwise)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator

import can
import pytest

from eha_control.canbus import udp_filter
from eha_control.tools import netns as netns_tools

PROBE = """
import json, sys, time, can
from eha_control.canbus.udp_filter import drop_own_frames
g = sys.argv[1]
rx, tx = can.Bus(interface="udp_multicast", channel=g), can.Bus(interface="udp_multicast", channel=g)
attached = drop_own_frames(rx, [0x110, 0x120, 5, 0x12345])
for i in (0x110, 0x120, 0x100, 5, 6, 0x12345, 0x12346, 0x7F, 0xFF):
    tx.send(can.Message(arbitration_id=i, is_extended_id=i > 0x7FF, data=b"12345678"))
time.sleep(0.05)
got = []
while (m := rx.recv(0.05)) is not None:
    got.append(m.arbitration_id)
rx.shutdown(); tx.shutdown()
print(json.dumps({"attached": attached, "got": got}))
"""


def test_the_pinned_python_can_packs_the_id_where_the_filter_reads_it() -> None:
    assert udp_filter.check_layout()


def test_other_interfaces_get_no_filter() -> None:
    with can.Bus(interface="virtual", channel="udp_filter_test") as bus:
        assert udp_filter.drop_own_frames(bus, [0x100]) is False


@pytest.fixture(scope="module")
def netns() -> Iterator[str]:
    reason = netns_tools.unavailable()
    if reason:
        pytest.skip(reason)
    with netns_tools.namespace(f"ehafilt{os.getpid()}") as name:
        yield name


def test_own_ids_are_dropped_in_the_kernel_others_pass_in_order(netns: str) -> None:
    out = subprocess.run(["ip", "netns", "exec", netns, sys.executable, "-c", PROBE, netns_tools.group()],
                         env=netns_tools.env(), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["attached"] is True
    assert r["got"] == [0x100, 6, 0x12346, 0x7F, 0xFF]  # fixint, uint8, uint16 and uint32 IDs all compared
