"""canbus/e2e.py: the CRC-8/SAE-J1850 check byte and the rolling-counter supervision."""
from __future__ import annotations

from eha_control.canbus.e2e import CounterCheck, crc8_sae_j1850, frame_crc, next_counter


def test_crc_check_value() -> None:
    # CRC-8/SAE-J1850 catalogue check value.
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_crc_matches_crccheck_on_random_payloads() -> None:
    """The hand-written CRC is crccheck's CRC-8/SAE-J1850 (kept for speed) on 2000 random inputs of 0-16 bytes."""
    import random

    from crccheck.crc import Crc8SaeJ1850

    rng = random.Random(1850)
    for _ in range(2000):
        data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(17)))
        assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data), data.hex()


def test_frame_crc_covers_the_data_id() -> None:
    payload = bytes(range(7))
    assert frame_crc(0x120, payload) == crc8_sae_j1850(bytes((0x20, 0x01)) + payload)
    assert frame_crc(0x120, payload) != frame_crc(0x110, payload)


def test_counters() -> None:
    assert [next_counter(c) for c in (0, 14, 15)] == [1, 15, 0]
    assert next_counter(255, 256) == 0
    cc = CounterCheck()
    seq = [13, 14, 15, 0, 1, 2]
    assert [cc.update("enc", c) for c in seq] == [0] * 6  # wrap 15 -> 0 is not a gap
    assert cc.update("enc", 5) == 2  # 3 and 4 lost
    assert cc.update("enc", 1) == 11  # 6..15, 0 lost: gaps are counted across the wrap
    assert cc.update("enc", 1) == 0 and cc.repeats["enc"] == 1  # repeat = stale, not a gap
    assert cc.update("prs", 7) == 0  # streams are independent
    assert cc.lost == {"enc": 13, "prs": 0} and cc.total_lost == 13 and cc.frames["enc"] == 9


def test_counter_ranges_per_stream() -> None:
    """One CounterCheck over streams of different counter ranges (the bridge's sensor kinds)."""
    cc = CounterCheck({"enc": 16, "sts": 256})
    assert [cc.update("enc", c) for c in (15, 0)] == [0, 0]  # 16 wraps
    assert [cc.update("sts", c) for c in (15, 16)] == [0, 0]  # 256 does not wrap at 16
    assert cc.update("sts", 0) == 239  # 17..255 lost
    assert cc.update("enc", 0) == 0 and cc.repeats == {"enc": 1}
    cc.reset()
    assert cc.update("enc", 9) == 0  # after a reset the first counter is no gap
