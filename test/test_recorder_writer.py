"""The composed recorder's bag writer thread is scheduled by the chain (recorder_node.schedule_writer):
SCHED_FIFO one below a realtime chain with writer_realtime (it shares the chain's GIL), else normal
scheduling at writer_nice. Real node, real thread, checked with sched_getscheduler on the thread."""
from __future__ import annotations

import os

import pytest
import rclpy


@pytest.fixture
def recorder(tmp_path, request):
    from eha_control.nodes.recorder_node import RecorderNode

    rclpy.init(args=["--ros-args", "-p", f"output:={tmp_path / 'w.mcap'}", "-p", "lockstep:=false",
                     *request.param])
    node = RecorderNode(composed=True)
    try:
        yield node
    finally:
        node.on_shutdown()
        node.destroy_node()
        rclpy.shutdown()


def _policy(node) -> tuple[int, int, int]:
    tid = node._writer.native_id
    return (os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_getparam(tid).sched_priority,
            os.getpriority(os.PRIO_PROCESS, tid))


@pytest.mark.parametrize("recorder", [()], indirect=True)
def test_below_a_realtime_chain(recorder) -> None:
    why = recorder.schedule_writer(10)
    if why:
        pytest.skip(f"needs root or CAP_SYS_NICE to set SCHED_FIFO (refused: {why})")
    assert _policy(recorder)[:2] == (os.SCHED_FIFO, 9)
    assert recorder.schedule_writer(0) == ""  # lockstep / normal chain: normal scheduling
    assert _policy(recorder)[:2] == (os.SCHED_OTHER, 0)


@pytest.mark.parametrize("recorder", [("-p", "writer_realtime:=false", "-p", "writer_nice:=5")], indirect=True)
def test_writer_realtime_off_keeps_normal_scheduling_at_writer_nice(recorder) -> None:
    assert recorder.schedule_writer(10) == ""
    assert _policy(recorder) == (os.SCHED_OTHER, 0, 5)
