"""A kernel filter for python-can's `udp_multicast` bus: drop the frames this end sent itself.

On udp_multicast every process on the group receives every frame, its own included (the multicast
loop is what delivers them to the others on the same host). python-can then unpacks each one
(select, recvmsg, msgpack, a Message: ~18 us of Python per frame, measured) only for the receiver
to discard it: the rig emulator hears its own 2.2 sensor frames per period, the CAN I/O child its
own VALVE_CMD (and is woken for it). A classic BPF socket filter (SO_ATTACH_FILTER, on the bus's
public `fileno()`) drops them in the kernel instead, the way SocketCAN's CAN_RAW_FILTER does.

The filter reads the arbitration ID where python-can's `pack_message` puts it (a msgpack map whose
first entries are "timestamp" as a float64, then "arbitration_id"): byte 35 of the payload holds the
ID's msgpack type. A datagram of another layout passes unfiltered, so a python-can that packs
differently costs CPU again but loses nothing; `check_layout()` says whether this one matches.
A second sender using one of the dropped IDs would be dropped as well: the filter is for the
emulator transport only (udp_multicast inside a test namespace), never for a real bus.
"""
from __future__ import annotations

import ctypes
import socket
import struct
from collections.abc import Iterable

import can

from eha_control.canbus.sockets import bus_socket

SO_ATTACH_FILTER = 26  # linux/socket.h
UDP_HEADER = 8  # a UDP socket's filter sees the datagram from its UDP header on
ID_TYPE_AT = 35  # payload offset of the arbitration ID's msgpack type byte (see check_layout)
# classic BPF opcodes (linux/filter.h)
LD_B_ABS, LD_H_ABS, LD_W_ABS = 0x30, 0x28, 0x20
JA, JEQ_K, JGT_K, RET_K = 0x05, 0x15, 0x25, 0x06
ACCEPT, DROP = 0xFFFFFFFF, 0


def check_layout() -> bool:
    """Whether this python-can packs the arbitration ID where the filter reads it."""
    from can.interfaces.udp_multicast.utils import pack_message

    data = pack_message(can.Message(arbitration_id=0x1234, timestamp=1.0, data=b"\0"))
    return data[ID_TYPE_AT] == 0xCD and data[ID_TYPE_AT + 1:ID_TYPE_AT + 3] == b"\x12\x34"


def program(drop_ids: Iterable[int]) -> list[tuple[int, int, int, int]]:
    """BPF instructions (code, jt, jf, k): drop a datagram whose arbitration ID is in `drop_ids`.

    The ID is a positive fixint (< 0x80: the type byte is the ID), a uint8 (0xcc), uint16 (0xcd) or uint32
    (0xce) followed by its value; any other type byte is a layout the filter does not know: accept."""
    ids = sorted({int(i) for i in drop_ids})
    n = len(ids)
    at = UDP_HEADER + ID_TYPE_AT
    cmp = 10  # index of the first comparison
    accept, drop = cmp + n, cmp + n + 1
    return [
        (LD_B_ABS, 0, 0, at),  # 0: A = type byte
        (JEQ_K, 5 - 1 - 1, 0, 0xCD),  # 1: uint16 -> 5
        (JEQ_K, 7 - 2 - 1, 0, 0xCC),  # 2: uint8 -> 7
        (JEQ_K, 9 - 3 - 1, 0, 0xCE),  # 3: uint32 -> 9
        (JGT_K, accept - 4 - 1, cmp - 4 - 1, 0x7F),  # 4: not a fixint: unknown layout, accept; else A is the ID
        (LD_H_ABS, 0, 0, at + 1),  # 5
        (JA, 0, 0, cmp - 6 - 1),  # 6
        (LD_B_ABS, 0, 0, at + 1),  # 7
        (JA, 0, 0, cmp - 8 - 1),  # 8
        (LD_W_ABS, 0, 0, at + 1),  # 9
        *[(JEQ_K, drop - (cmp + i) - 1, 0, k) for i, k in enumerate(ids)],
        (RET_K, 0, 0, ACCEPT),
        (RET_K, 0, 0, DROP),
    ]


def drop_own_frames(bus: can.BusABC, drop_ids: Iterable[int]) -> bool:
    """Attach the filter to a udp_multicast bus's socket; False (nothing attached) on another interface or
    a python-can whose layout differs."""
    if type(bus).__name__ != "UdpMulticastBus" or not check_layout():
        return False
    insns = program(drop_ids)
    code = b"".join(struct.pack("HBBI", *ins) for ins in insns)
    buf = ctypes.create_string_buffer(code, len(code))
    fprog = struct.pack("HL", len(insns), ctypes.addressof(buf))
    with bus_socket(bus) as sock:
        if sock is None:
            return False
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    return True
