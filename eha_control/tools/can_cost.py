"""What one rig-emulator period costs, part by part: python -m eha_control.tools.can_cost [--frames N].

Process CPU per call (time.process_time over N calls) of:
- python-can `send` of one ENCODER frame and `recv(0)` of one queued frame on the bus (udp_multicast by
  default, on a random group: run it inside a private network namespace, docs/rig.md), with python-can's
  msgpack pack and unpack and the raw `recvmsg` apart;
- the readiness `poll(0)` the emulator asks before a read, and python-can's own `select(0)`;
- `time.sleep` of half a period and its wake-up;
- one emulator step (`RigEmulator.step`: codec, driver logic, plant) on python-can's in-process `virtual`
  bus with one VALVE_CMD per step, less the virtual bus's own send and receive measured beside it.

One line per figure; docs/performance.md quotes them. Not a test: the figures are this machine's.
"""
from __future__ import annotations

import os
import select
import socket
import sys
import time
from collections.abc import Callable

import can

from eha_control.tools.errors import OneLineParser


def per_call(fn: Callable[[], object], n: int) -> float:
    """Process CPU per call of fn over n calls [us]."""
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n * 1e6


def per_read(send: Callable[[], object], read: Callable[[], object], n: int, batch: int = 100) -> float:
    """Process CPU per read [us] of frames sent `batch` at a time (a receive buffer holds a batch)."""
    total = 0.0
    for _ in range(n // batch):
        for _ in range(batch):
            send()
        t0 = time.process_time()
        for _ in range(batch):
            read()
        total += time.process_time() - t0
    return total / (n // batch * batch) * 1e6


def bus_costs(interface: str, channel: str, n: int) -> dict[str, float]:
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message

    from eha_control.canbus.codec import RigCodec

    frame = RigCodec().encode_encoder(0.001, 1, 0.0)
    out: dict[str, float] = {}
    with can.Bus(interface=interface, channel=channel) as tx, can.Bus(interface=interface, channel=channel) as rx:
        out["send_us"] = per_call(lambda: tx.send(frame), n)
        out["recv_us"] = per_read(lambda: tx.send(frame), lambda: rx.recv(0), n)
        if interface == "udp_multicast":
            # the socket itself (a duplicate of the bus's descriptor): the kernel's part of a read apart
            with socket.socket(fileno=os.dup(rx.fileno())) as sock:
                out["recvmsg_us"] = per_read(lambda: tx.send(frame), lambda: sock.recvmsg(4096, 1024), n)
            data = pack_message(frame)
            out["msgpack_pack_us"] = per_call(lambda: pack_message(frame), n)
            out["msgpack_unpack_us"] = per_call(lambda: unpack_message(data, replace={"timestamp": 1.0},
                                                                       check=True), n)
        poller = select.poll()
        poller.register(rx.fileno(), select.POLLIN)
        out["poll0_us"] = per_call(lambda: poller.poll(0), n)
        out["select0_us"] = per_call(lambda: select.select([rx.fileno()], [], [], 0), n)
    return out


def step_cost(n: int) -> dict[str, float]:
    """One emulator step on the virtual bus with a VALVE_CMD per step, and that bus's own costs."""
    from eha_control.canbus.codec import RigCodec
    from eha_sim.rig_emulator import RigEmulator

    codec = RigCodec()
    cmds = [codec.encode_valve(1.0, k % codec.counter_modulo("valve")) for k in range(n)]
    with can.Bus(interface="virtual", channel="can_cost", receive_own_messages=False) as bridge, \
            can.Bus(interface="virtual", channel="can_cost", receive_own_messages=False) as bus:
        emu = RigEmulator(bus)
        it = iter(cmds)

        def one() -> None:
            bridge.send(next(it))
            emu.step(1e-3)
            while bridge.recv(0) is not None:  # what the bridge would read, not counted below
                pass
        step = per_call(one, n)
        frame = cmds[0]
        send = per_call(lambda: bridge.send(frame), n)
        recv = per_read(lambda: bus.send(frame), lambda: bridge.recv(0), n)
    sent = emu.stats["sent"] / n  # frames the emulator sent per step
    # the step's own CPU, less the virtual bus's sends (the bridge's one, the emulator's) and reads of a frame
    # (the emulator's one, the bridge's); the reads that find nothing are left in (an upper bound)
    return {"step_on_virtual_us": step, "virtual_send_us": send, "virtual_recv_us": recv,
            "frames_sent_per_step": sent, "step_us": step - (1.0 + sent) * (send + recv)}


def sleep_cost(n: int, period: float = 1e-3) -> float:
    return per_call(lambda: time.sleep(0.5 * period), n)


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog="can_cost", description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20_000, help="calls per figure")
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface")
    ap.add_argument("--channel", default="239.74.250.1", help="its channel (udp_multicast: a group)")
    args = ap.parse_args(argv)
    if args.frames < 100:
        ap.error("--frames must be at least 100")
    if args.interface == "udp_multicast" and set(os.listdir("/sys/class/net")) != {"lo"}:
        print("can_cost: udp_multicast must not leave loopback: run it inside a private network namespace "
              "(ip netns exec NS ..., docs/rig.md)", file=sys.stderr)
        return 2
    try:
        figures = bus_costs(args.interface, args.channel, args.frames)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        print(f"can_cost: cannot use {args.interface}:{args.channel}: {exc}", file=sys.stderr)
        return 2
    figures["sleep_half_period_us"] = sleep_cost(min(args.frames, 2000))
    figures.update(step_cost(args.frames))
    for k, v in figures.items():
        print(f"{k:24s} {v:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
