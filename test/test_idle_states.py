"""Idle-state bound (/dev/cpu_dma_latency): held by a node process while it runs, released at exit.

Why it matters is measured in docs/performance.md "Idle states" (a sleep/wake cost 64 us of CPU on this VM with
halting idle CPUs, 22 us with polling ones; the CAN graph's CPU fell by a third).
"""
from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eha_control.rt import loop
from eha_control.rt.loop import CPU_DMA_LATENCY, hold_cpu_dma_latency

pytestmark = pytest.mark.realtime  # runs on the real clock: in the one realtime xdist group (conftest)

BIN = Path(sys.executable).parent
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _release_last() -> None:
    os.close(loop._dma_fds.pop())


def test_hold_writes_a_native_s32_and_keeps_the_file_open(tmp_path):
    f = tmp_path / "lat"
    f.write_bytes(b"")
    assert hold_cpu_dma_latency(0, str(f)) == ""
    fd = loop._dma_fds[-1]
    os.fstat(fd)  # still open: the kernel keeps the request only while the file is open
    assert f.read_bytes() == struct.pack("i", 0)
    _release_last()


def test_negative_leaves_the_system_alone_and_failures_say_why(tmp_path):
    n = len(loop._dma_fds)
    assert hold_cpu_dma_latency(-1, str(tmp_path / "absent" / "lat")) == ""
    why = hold_cpu_dma_latency(0, str(tmp_path / "absent" / "lat"))
    assert "No such file" in why and len(loop._dma_fds) == n


def _read_latency() -> int:
    with open(CPU_DMA_LATENCY, "rb") as f:
        return struct.unpack("i", f.read(4))[0]


def _holds(pid: int) -> bool:
    """Process `pid` has /dev/cpu_dma_latency open (a request the kernel keeps until the file closes)."""
    fds = Path(f"/proc/{pid}/fd")
    return any(os.readlink(fd) == CPU_DMA_LATENCY for fd in fds.iterdir() if fd.is_symlink())


@pytest.mark.skipif(not os.path.exists(CPU_DMA_LATENCY) or os.geteuid() != 0,
                    reason="holding /dev/cpu_dma_latency needs root and the device")
def test_node_holds_zero_while_it_runs_and_releases_it_at_exit():
    """The node holds a request open and the bound in force is 0 meanwhile; at exit the request goes."""
    proc = subprocess.Popen([str(BIN / "reference_node"), "--ros-args", "-p", "cpu_dma_latency:=0"], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while not _safe_holds(proc.pid):
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() - t0 < 30.0, "the node never held the bound"
            time.sleep(0.05)
        assert _read_latency() == 0
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    # released: with no process left holding a request, the bound is no longer 0 (nodes of tests running
    # in parallel may hold one; then their requests explain a 0)
    holders = [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit() and _safe_holds(int(d.name))]
    assert proc.pid not in holders
    if not holders:
        assert _read_latency() != 0


def _safe_holds(pid: int) -> bool:
    try:
        return _holds(pid)
    except OSError:  # the process ended while we looked
        return False
