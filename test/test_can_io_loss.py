"""The CAN I/O child dies under the bridge node (killed, crashed): the node says so once and stops with
exit code 1, whether it is composed (chain_node drains the pipe) or alone; a child stopped on request is no
loss. Real node, real child process (its bus may fail to open here: it keeps retrying, which is enough)."""
from __future__ import annotations

import os
import signal

import pytest
import rclpy

from eha_control.canbus.io import ChildProcessIo


@pytest.fixture
def node(tmp_path):
    from eha_control.nodes.can_bridge_node import CanBridgeNode

    rclpy.init(args=["--ros-args", "-p", "interface:=udp_multicast", "-p", "channel:=239.74.250.1",
                     "-p", "rt_priority:=0", "-p", "chain_io:=false",  # composed with the I/O child
                     "-p", f"summary_path:={tmp_path / 'bridge.json'}"])
    n = CanBridgeNode(composed=True)
    try:
        yield n
    finally:
        n.on_shutdown()
        n.destroy_node()
        rclpy.shutdown()


def test_a_killed_io_child_stops_the_node_with_exit_code_1(node) -> None:
    io = node.io
    assert isinstance(io, ChildProcessIo)
    node.check_io()
    assert not node.done and node.io_lost == ""  # running: nothing to say
    os.kill(io.proc.pid, signal.SIGKILL)
    io.proc.join(timeout=10)
    assert not node.drain_one()  # the chain's drain finds the pipe closed ...
    assert node.done and node.exit_code == 1  # ... and the node stops the chain's loop
    assert "exit code -9" in node.io_lost
    lost = node.io_lost
    node.check_io()
    assert node.io_lost == lost  # said once


def test_a_child_stopped_on_request_is_no_loss(node) -> None:
    node.io.stop()
    node.check_io()
    assert not node.done and node.exit_code == 0 and node.io_lost == ""
