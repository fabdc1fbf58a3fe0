"""End-to-end protection of the rig's CAN frames (ROS-free): the CRC-8/SAE-J1850 check byte over (data ID,
payload) and the rolling counter, as AUTOSAR E2E profiles do. The codec computes and checks the CRC of each
frame; `CounterCheck` supervises the counters of the received streams (lost frames, repeats), for the bridge
(sensor frames) and the rig emulator (VALVE_CMD) alike."""
from __future__ import annotations

__all__ = ["CounterCheck", "crc8_sae_j1850", "frame_crc", "next_counter"]


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return table


_CRC8_TABLE = _crc8_table()


def crc8_sae_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF, not reflected (check('123456789') = 0x4B).

    Table-driven by hand because it is faster than crccheck's `Crc8SaeJ1850.calc` (test_can_codec
    cross-checks the two): per 9-byte frame input (data ID + 7 data bytes), best of 7 timeit repeats
    of 100 000 calls, 0.32 us here against 6.5 us (2-core VM, 2026-12-21, Python 3.11, crccheck 1.3.1).
    """
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(frame_id: int, payload: bytes | bytearray) -> int:
    """Frame CRC: CRC-8/SAE-J1850 over the data ID (frame ID as 2 bytes, low first) then the payload."""
    return crc8_sae_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(payload))


def next_counter(c: int, modulo: int = 16) -> int:
    """Next rolling-counter value."""
    return (c + 1) % modulo


class CounterCheck:
    """Rolling-counter supervision per stream: counts frames, lost frames (gaps) and repeats.

    A gap of n means n frames were lost between two received ones. Gaps are counted modulo the
    counter range, so an outage of a multiple of `modulo` frames is invisible (use timestamps for that).
    `modulo`: one counter range for every stream, or one per stream key.
    """

    def __init__(self, modulo: int | dict[str, int] = 16) -> None:
        self.modulo = modulo
        self.last: dict[str, int] = {}
        self.frames: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        self.repeats: dict[str, int] = {}

    def update(self, key: str, counter: int) -> int:
        """Record a received counter for stream `key`; return frames lost since the previous one (0 on first)."""
        self.frames[key] = self.frames.get(key, 0) + 1
        prev = self.last.get(key)
        self.last[key] = counter
        if prev is None:
            self.lost.setdefault(key, 0)
            return 0
        modulo = self.modulo if isinstance(self.modulo, int) else self.modulo[key]
        gap = (counter - prev - 1) % modulo
        if gap == modulo - 1:  # same counter again: stale / repeated frame
            self.repeats[key] = self.repeats.get(key, 0) + 1
            return 0
        self.lost[key] = self.lost.get(key, 0) + gap
        return gap

    def reset(self, key: str | None = None) -> None:
        """Forget the last counter (of one stream, or all), e.g. after a known outage."""
        if key is None:
            self.last.clear()
        else:
            self.last.pop(key, None)

    @property
    def total_lost(self) -> int:
        return sum(self.lost.values())
