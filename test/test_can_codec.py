"""RigCodec: DBC contents, encode/decode round trips within the DBC resolution, counters, malformed frames."""
from __future__ import annotations

import math

import can
import cantools
import pytest

from eha_control.canbus.codec import (
    DEFAULT_NAMES,
    DriverState,
    DriverStatus,
    FrameError,
    RigCodec,
    default_dbc_path,
    driver_state,
)


@pytest.fixture(scope="module")
def codec() -> RigCodec:
    return RigCodec()


def within_resolution(codec: RigCodec, kind: str, key: str, sent: float, got: float) -> bool:
    """cantools encodes raw = round(value / scale), so a round trip is exact to half a step.

    The 1e-9 relative slack covers float rounding of value/scale and raw*scale.
    """
    half = 0.5 * codec.resolution(kind, key)
    return abs(got - sent) <= half * (1.0 + 1e-9) + 1e-12 * abs(sent)


def test_dbc_contents() -> None:
    db = cantools.database.load_file(str(default_dbc_path()), strict=True)
    assert db.dbc.attributes["Baudrate"].value == 1_000_000
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {"VALVE_CMD": 0x100, "DRIVER_STATUS": 0x101, "ENCODER": 0x110, "PRESSURES": 0x120,
                   "SUPPLY": 0x130}
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame and m.comment
        assert m.cycle_time == (10 if m.name in ("SUPPLY", "DRIVER_STATUS") else 1)
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} undocumented"
    assert min(ids.values()) == ids["VALVE_CMD"]  # command wins arbitration


def test_resolutions(codec: RigCodec) -> None:
    assert codec.resolution("valve", "current_mA") == pytest.approx(1e-3)
    assert codec.resolution("encoder", "x1") == pytest.approx(1e-7)
    assert codec.resolution("encoder", "x2") == pytest.approx(1e-4)
    assert codec.resolution("pressures", "pa") == pytest.approx(100.0)
    assert codec.resolution("supply", "ps") == pytest.approx(100.0)
    assert codec.limits("pressures", "pb") == (0.0, 35e6)
    assert codec.limits("valve", "current_mA") == (-20.0, 20.0)


@pytest.mark.parametrize("current", [-20.0, -7.34567, -0.0004, 0.0, 0.0006, 2.5, 12.3456, 20.0])
@pytest.mark.parametrize("enable", [True, False])
def test_valve_round_trip(codec: RigCodec, current: float, enable: bool) -> None:
    for counter in range(16):
        msg = codec.encode_valve(current, counter, enable)
        assert msg.arbitration_id == 0x100 and msg.dlc == 8 and not msg.is_extended_id
        kind, f = codec.decode(msg)
        assert kind == "valve"
        assert within_resolution(codec, "valve", "current_mA", current, f["current_mA"])
        assert f["enable"] is enable and f["counter"] == counter


@pytest.mark.parametrize("x1", [-0.5, -0.05, -1.23456789e-3, 0.0, 3.3e-8, 0.0123456789, 0.05, 0.5])
@pytest.mark.parametrize("x2", [-3.0, -0.0268912, 0.0, 0.00005, 0.3])
def test_encoder_round_trip(codec: RigCodec, x1: float, x2: float) -> None:
    kind, f = codec.decode(codec.encode_encoder(x1, 9, x2))
    assert kind == "encoder" and f["counter"] == 9
    assert within_resolution(codec, "encoder", "x1", x1, f["x1"])
    assert within_resolution(codec, "encoder", "x2", x2, f["x2"])


@pytest.mark.parametrize("pa", [0.0, 49.9, 101325.4, 1.05e7 + 37.0, 2.1e7, 35e6])
@pytest.mark.parametrize("pb", [0.0, 250.0, 9.87654e6, 35e6])
def test_pressures_round_trip(codec: RigCodec, pa: float, pb: float) -> None:
    kind, f = codec.decode(codec.encode_pressures(pa, pb, 4))
    assert kind == "pressures" and f["counter"] == 4
    assert within_resolution(codec, "pressures", "pa", pa, f["pa"])
    assert within_resolution(codec, "pressures", "pb", pb, f["pb"])
    # x3 = pa - pb carries both rounding errors: at most one step (100 Pa).
    assert abs(f["x3"] - (pa - pb)) <= 100.0 * (1 + 1e-9)


@pytest.mark.parametrize("ps", [0.0, 1.0e7 + 49.0, 2.1e7, 35e6])
@pytest.mark.parametrize("temp", [-40.0, 21.237, 40.0, 150.0])
def test_supply_round_trip(codec: RigCodec, ps: float, temp: float) -> None:
    kind, f = codec.decode(codec.encode_supply(ps, 15, temp))
    assert kind == "supply" and f["counter"] == 15
    assert within_resolution(codec, "supply", "ps", ps, f["ps"])
    assert within_resolution(codec, "supply", "oil_temp", temp, f["oil_temp"])


@pytest.mark.parametrize("bits", [0, 0x01, 0x03, 0x05, 0x09, 0x11, 0x21, 0x41, 0x7F])
def test_status_round_trip(codec: RigCodec, bits: int) -> None:
    kind, f = codec.decode(codec.encode_status(-3.2109, bits, 7, cmd_age_ms=12, bad_frames=300, bus_off_count=2))
    assert kind == "status"
    assert within_resolution(codec, "status", "applied_mA", -3.2109, f["applied_mA"])
    assert f["status_bits"] == bits and f["counter"] == 7
    assert f["cmd_age_ms"] == 12 and f["bad_frames"] == 300 % 256 and f["bus_off_count"] == 2
    assert f["state"] == driver_state(bits)


def test_driver_state_priority() -> None:
    S = DriverStatus
    assert driver_state(S.ENABLED) == DriverState.OK
    assert driver_state(0) == DriverState.DISABLED
    assert driver_state(S.ENABLED | S.CURRENT_LIMIT) == DriverState.CURRENT_LIMIT
    assert driver_state(S.WATCHDOG | S.CURRENT_LIMIT) == DriverState.WATCHDOG
    assert driver_state(S.ENABLED | S.WATCHDOG | S.FAULT) == DriverState.FAULT


def test_encoders_saturate_and_reject_nan(codec: RigCodec) -> None:
    _, f = codec.decode(codec.encode_pressures(-5e3, 4e7, 0))
    assert f["pa"] == 0.0 and f["pb"] == 35e6
    _, f = codec.decode(codec.encode_valve(25.0, 0))
    assert f["current_mA"] == pytest.approx(20.0)
    _, f = codec.decode(codec.encode_encoder(1.0, 0, -10.0))
    assert f["x1"] == pytest.approx(0.5) and f["x2"] == pytest.approx(-3.2768)
    with pytest.raises(ValueError):
        codec.encode_valve(math.nan, 0)


def test_counter_wrap(codec: RigCodec) -> None:
    assert codec.counter_modulo("encoder") == 16
    _, f = codec.decode(codec.encode_encoder(0.0, 16 + 3))
    assert f["counter"] == 3  # counter is sent modulo 16


def test_unknown_and_error_frames_are_none(codec: RigCodec) -> None:
    assert codec.decode(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))) is None
    ext = codec.encode_valve(1.0, 0)
    ext.is_extended_id = True  # 29-bit 0x100 is a different frame
    assert codec.decode(ext) is None
    assert codec.decode(can.Message(arbitration_id=0x100, is_error_frame=True, is_extended_id=False)) is None


def test_malformed_frames_raise(codec: RigCodec) -> None:
    good = codec.encode_pressures(1e7, 1e7, 3)
    assert issubclass(FrameError, ValueError)
    short = can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes(good.data[:7]), dlc=7)
    with pytest.raises(FrameError, match="DLC") as err:
        codec.decode(short)
    assert err.value.kind == "dlc"
    with pytest.raises(FrameError, match="DLC") as err:
        codec.decode(can.Message(arbitration_id=0x110, is_extended_id=False, data=b""))
    assert err.value.kind == "dlc"
    bad = bytearray(good.data)
    bad[2] ^= 0x10  # single bit flip
    with pytest.raises(FrameError, match="CRC") as err:
        codec.decode(can.Message(arbitration_id=0x120, is_extended_id=False, data=bad))
    assert err.value.kind == "crc"
    # The CRC includes the frame ID: a valid ENCODER payload under the PRESSURES ID is rejected.
    enc = codec.encode_encoder(0.001, 3)
    with pytest.raises(FrameError, match="CRC"):
        codec.decode(can.Message(arbitration_id=0x120, is_extended_id=False, data=enc.data))
    with pytest.raises(FrameError, match="remote") as err:
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8))
    assert err.value.kind == "remote"
    with pytest.raises(ValueError, match="kind"):
        FrameError("bad", "text")


def test_implausible_value_raises(codec: RigCodec) -> None:
    # p_a raw field covers 0..104.8575 MPa but the transducer range is 0..35 MPa.
    msg = codec.db.get_message_by_name("PRESSURES")
    payload = bytearray(msg.encode({"p_a": 50e6, "p_b": 0, "counter": 0, "crc": 0}, strict=False))
    payload[7] = codec._crc(0x120, payload[:7])
    with pytest.raises(FrameError, match="outside") as err:
        codec.decode(can.Message(arbitration_id=0x120, is_extended_id=False, data=payload))
    assert err.value.kind == "range"


FOREIGN_DBC = """VERSION ""
NS_ :
BS_:
BU_: PLC RIG
BO_ 1024 SV_SET: 4 PLC
 SG_ I_set : 0|16@1- (0.01,0) [-100|100] "mA" RIG
 SG_ alive : 16|8@1+ (1,0) [0|255] "" RIG
BO_ 1025 POS: 4 RIG
 SG_ pos_mm : 0|24@1- (0.001,0) [0|0] "mm" PLC
BO_ 1026 PRESS: 6 RIG
 SG_ pA_bar : 0|16@1+ (0.01,0) [0|400] "bar" PLC
 SG_ pB_bar : 16|16@1+ (0.01,0) [0|400] "bar" PLC
 SG_ spare : 32|16@1+ (1,0) [0|0] "" PLC
"""


def test_foreign_dbc_by_name_map(tmp_path) -> None:
    path = tmp_path / "foreign.dbc"
    path.write_text(FOREIGN_DBC)
    names = {
        "valve_cmd_msg": "SV_SET", "valve_current": "I_set", "valve_enable": None, "valve_counter": "alive",
        "valve_crc": None, "encoder_msg": "POS", "encoder_position": "pos_mm", "encoder_velocity": None,
        "encoder_counter": None, "encoder_crc": None, "pressures_msg": "PRESS", "pressure_a": "pA_bar",
        "pressure_b": "pB_bar", "pressures_counter": None, "pressures_crc": None, "supply_msg": None,
        "status_msg": None,
    }
    c = RigCodec(path, names)
    assert c.counter_modulo("valve") == 256 and not c.has("supply") and not c.has("encoder", "x2")
    kind, f = c.decode(c.encode_valve(-12.345, 300))
    assert kind == "valve" and f["current_mA"] == pytest.approx(-12.345, abs=0.0051) and f["counter"] == 300 % 256
    kind, f = c.decode(c.encode_encoder(0.0123456, 0))
    assert kind == "encoder" and f["x1"] == pytest.approx(0.0123456, abs=0.5e-6) and f["counter"] is None
    kind, f = c.decode(c.encode_pressures(1.23456e7, 2e5, 0))  # Pa in, bar on the wire
    assert f["pa"] == pytest.approx(1.23456e7, abs=500.0) and f["pb"] == pytest.approx(2e5, abs=500.0)
    assert c.resolution("pressures", "pa") == pytest.approx(1000.0)
    with pytest.raises(KeyError):
        c.encode_supply(2e7, 0)


def test_name_map_errors(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown name-map keys"):
        RigCodec(names={"valve_curent": "x"})
    with pytest.raises(ValueError, match="no signal"):
        RigCodec(names={"encoder_position": "pos"})
    with pytest.raises(ValueError, match="no message"):
        RigCodec(names={"supply_msg": "HPU_STATUS"})
    with pytest.raises(ValueError, match="required"):
        RigCodec(names={"pressure_b": None})
    assert set(DEFAULT_NAMES) >= {"valve_cmd_msg", "valve_current", "encoder_msg", "status_bits"}


MOTOROLA_DBC = """VERSION ""
NS_ :
BS_:
BU_: PLC RIG
BO_ 1024 SV_SET: 4 PLC
 SG_ I_set : 7|16@0- (0.01,0) [-100|100] "mA" RIG
BO_ 1025 POS: 4 RIG
 SG_ pos_mm : 7|24@0- (0.001,0) [0|0] "mm" PLC
BO_ 1026 PRESS: 4 RIG
 SG_ pA_bar : 7|16@0+ (0.01,0) [0|400] "bar" PLC
 SG_ pB_bar : 23|16@0+ (0.01,0) [0|400] "bar" PLC
"""
_MOTOROLA_NAMES = {
    "valve_cmd_msg": "SV_SET", "valve_current": "I_set", "valve_enable": None, "valve_counter": None,
    "valve_crc": None, "encoder_msg": "POS", "encoder_position": "pos_mm", "encoder_velocity": None,
    "encoder_counter": None, "encoder_crc": None, "pressures_msg": "PRESS", "pressure_a": "pA_bar",
    "pressure_b": "pB_bar", "pressures_counter": None, "pressures_crc": None, "supply_msg": None,
    "status_msg": None,
}


def _random_frames(c: RigCodec, seed: int) -> list[can.Message]:
    """Frames of every kind the codec has, over each signal's whole range (plus saturation beyond it)."""
    import random

    rng = random.Random(seed)

    def val(kind: str, key: str) -> float:
        lo, hi = c.limits(kind, key) if c.has(kind, key) else (0.0, 0.0)
        return rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))

    out = []
    for i in range(300):
        out.append(c.encode_valve(val("valve", "current_mA"), i, enable=bool(i % 2)))
        out.append(c.encode_encoder(val("encoder", "x1"), i, val("encoder", "x2")))
        out.append(c.encode_pressures(val("pressures", "pa"), val("pressures", "pb"), i))
        if c.has("supply"):
            out.append(c.encode_supply(val("supply", "ps"), i, val("supply", "oil_temp")))
        if c.has("status"):
            out.append(c.encode_status(val("status", "applied_mA"), rng.randrange(256), i, rng.uniform(0, 255),
                                       rng.randrange(1000), rng.randrange(1000)))
    return out


def _cantools_only(c: RigCodec) -> RigCodec:
    """The same codec with every precompiled layout and plan removed: cantools encodes and decodes."""
    import copy

    ref = copy.copy(c)
    ref._msgs = {k: copy.copy(m) for k, m in c._msgs.items()}
    for m in ref._msgs.values():
        m.layout = m.plan = None
    ref._by_id = {key: ref._msgs[m.kind] for key, m in c._by_id.items()}
    return ref


@pytest.mark.parametrize("dbc", ["default", "foreign"])
def test_precompiled_layout_equals_cantools(tmp_path, dbc: str) -> None:
    if dbc == "default":
        c = RigCodec()
    else:
        path = tmp_path / "foreign.dbc"
        path.write_text(FOREIGN_DBC)
        c = RigCodec(path, {**_MOTOROLA_NAMES, "valve_counter": "alive"})
    assert all(m.layout is not None for m in c._msgs.values())
    ref = _cantools_only(c)
    frames, ref_frames = _random_frames(c, 3), _random_frames(ref, 3)
    assert [bytes(f.data) for f in frames] == [bytes(f.data) for f in ref_frames]  # encode: bit identical
    for f in frames:
        assert c.decode(f) == ref.decode(f)  # decode: equal values (same conversions)
        assert c._msgs[c.decode(f)[0]].message.decode(bytes(f.data), decode_choices=False) == \
            c._msgs[c.decode(f)[0]].layout.unpack(bytes(f.data))


def test_motorola_dbc_falls_back_to_cantools(tmp_path) -> None:
    path = tmp_path / "motorola.dbc"
    path.write_text(MOTOROLA_DBC)
    c = RigCodec(path, _MOTOROLA_NAMES)
    assert all(m.layout is None for m in c._msgs.values())
    kind, f = c.decode(c.encode_valve(-12.345, 0))
    assert kind == "valve" and f["current_mA"] == pytest.approx(-12.345, abs=0.0051)
    kind, f = c.decode(c.encode_pressures(1.23456e7, 2e5, 0))
    assert f["pa"] == pytest.approx(1.23456e7, abs=500.0) and f["pb"] == pytest.approx(2e5, abs=500.0)
    raw = cantools.database.load_file(str(path)).get_message_by_name("POS").encode({"pos_mm": -1.5})
    kind, f = c.decode(can.Message(arbitration_id=1025, is_extended_id=False, data=raw, dlc=4))
    assert f["x1"] == pytest.approx(-1.5e-3)
