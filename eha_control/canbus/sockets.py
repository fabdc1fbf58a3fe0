"""Kernel socket options of a socket-based python-can bus (socketcan, udp_multicast), through its public
`fileno()`: the bus's descriptor is duplicated, the option set on the duplicate (the same kernel socket),
and the duplicate closed. Interfaces without a socket (virtual, vendor drivers) are left alone."""
from __future__ import annotations

import contextlib
import os
import select
import socket
from collections.abc import Callable, Iterator
from typing import Any

import can

__all__ = ["SO_RCVBUFFORCE", "bus_socket", "readable", "set_rx_buffer"]

SO_RCVBUFFORCE = 33  # Linux: SO_RCVBUF beyond net.core.rmem_max (needs CAP_NET_ADMIN)


@contextlib.contextmanager
def bus_socket(bus: can.BusABC) -> Iterator[socket.socket | None]:
    """The bus's kernel socket as a duplicate `socket.socket` (closed on exit), or None if it has none."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError, ValueError):
        fd = -1
    sock = None
    if isinstance(fd, int) and fd >= 0:
        dup = os.dup(fd)
        try:
            sock = socket.socket(fileno=dup)
        except OSError:  # not a socket (an event descriptor of a vendor driver)
            os.close(dup)
    try:
        yield sock
    finally:
        if sock is not None:
            sock.close()


def set_rx_buffer(bus: can.BusABC, nbytes: int) -> int:
    """Enlarge the kernel receive buffer of a socket-based bus; its effective size [bytes], or 0 (no socket,
    or nbytes <= 0: left alone).

    A receiver that stalls (CPU contention) longer than the buffer holds loses frames silently; the
    default ~200 kB holds about 50 ms of the rig's 4 frames/ms.
    """
    if nbytes <= 0:
        return 0
    with bus_socket(bus) as sock:
        if sock is None:
            return 0
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, int(nbytes))
                break
            except OSError:
                continue
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def readable(source: Any) -> Callable[[], bool]:
    """A cheap "is something queued?" on anything with a `fileno()` (a socket-based bus, a pipe's Connection):
    one poll(2) on a poll object made once (`Connection.poll` builds a selector per call, and a python-can
    `recv(timeout=0)` runs its whole receive path, ~15 us of Python each at 1 kHz or more). Raises what
    `fileno()` raises for a source without a descriptor (NotImplementedError for python-can's virtual bus)."""
    p = select.poll()
    p.register(source.fileno(), select.POLLIN)
    return lambda: bool(p.poll(0))
