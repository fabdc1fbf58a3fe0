"""canbus/sockets.py: kernel socket options through a bus's public fileno() (no private attributes)."""
from __future__ import annotations

import os
import socket
import uuid

import can

from eha_control.canbus.sockets import bus_socket, set_rx_buffer


class SocketBus(can.BusABC):
    """A bus whose fileno() is a real kernel UDP socket (as udp_multicast's and socketcan's are)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        super().__init__(channel="sock")

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError

    def _recv_internal(self, timeout: float | None):  # noqa: ANN202 - python-can's signature
        return None, False

    def shutdown(self) -> None:
        self.sock.close()
        super().shutdown()


def test_rx_buffer_is_set_on_the_bus_socket_and_its_descriptor_stays_open() -> None:
    bus = SocketBus()
    try:
        before = bus.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        got = set_rx_buffer(bus, 4 * before)
        assert got == bus.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) > before  # the same kernel socket
        os.fstat(bus.fileno())  # the bus's own descriptor is still open (only the duplicate was closed)
        assert set_rx_buffer(bus, 0) == 0  # 0: left alone
        assert bus.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) == got
    finally:
        bus.shutdown()


def test_a_bus_without_a_socket_is_left_alone() -> None:
    bus = can.Bus(interface="virtual", channel=f"eha_sock_{uuid.uuid4().hex}")
    try:
        assert set_rx_buffer(bus, 1 << 20) == 0
        with bus_socket(bus) as sock:
            assert sock is None
    finally:
        bus.shutdown()


def test_a_descriptor_that_is_not_a_socket_is_left_alone() -> None:
    r, w = os.pipe()

    class PipeBus(SocketBus):
        def fileno(self) -> int:
            return r

    bus = PipeBus()
    try:
        assert set_rx_buffer(bus, 1 << 20) == 0
        os.fstat(r)  # still open
    finally:
        bus.shutdown()
        os.close(r)
        os.close(w)


def test_readable_says_whether_something_is_queued_and_refuses_a_source_without_a_descriptor() -> None:
    import socket

    import can
    import pytest

    from eha_control.canbus.sockets import readable

    a, b = socket.socketpair()
    try:
        queued = readable(b)
        assert not queued()
        a.send(b"x")
        assert queued()
        b.recv(1)
        assert not queued()
    finally:
        a.close()
        b.close()
    with can.Bus(interface="virtual", channel="eha_readable") as bus, pytest.raises(NotImplementedError):
        readable(bus)  # the rig emulator then falls back to recv(timeout=0)
