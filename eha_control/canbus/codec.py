"""CAN codec for the EHA test rig: valve command, encoder, pressures, supply and driver status.

`RigCodec` wraps a cantools DBC (default `config/eha_rig.dbc`) and a signal-name map, so a rig with
another DBC is used by passing names instead of editing code. The API works in SI units (m, m/s, Pa)
and mA; the codec converts from/to the DBC signal's unit (m, mm, um, Pa, kPa, MPa, bar, mA, A, ...).
Every frame may carry a rolling counter and a CRC-8/SAE-J1850 byte over (data ID, payload); frames
with a wrong DLC, a bad CRC or an implausible (out-of-range) value raise `FrameError`.

Speed: each message's bit layout is compiled once from the DBC (`_Layout`: shift, mask and sign of
every Intel-order integer signal) and fused with the name map into a `_Plan`, so a frame is packed or
unpacked as one Python int in one pass over its mapped signals; the raw/physical conversion is the
signal's own cantools conversion, so values are bit-identical to `cantools` encode/decode. A
message the layout cannot express (Motorola byte order, IEEE float or multiplexed signals) is
encoded and decoded by cantools as before. Measured ~4-6x faster per frame than cantools.
"""
from __future__ import annotations

import enum
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can
import cantools

from eha_control.canbus.e2e import frame_crc

KINDS = ("valve", "encoder", "pressures", "supply", "status")

#: Default signal-name map, matching config/eha_rig.dbc. None = signal (or message) not present.
DEFAULT_NAMES: dict[str, str | None] = {
    "valve_cmd_msg": "VALVE_CMD",
    "valve_current": "current_cmd",
    "valve_enable": "enable",
    "valve_counter": "counter",
    "valve_crc": "crc",
    "encoder_msg": "ENCODER",
    "encoder_position": "position",
    "encoder_velocity": "velocity",
    "encoder_counter": "counter",
    "encoder_crc": "crc",
    "pressures_msg": "PRESSURES",
    "pressure_a": "p_a",
    "pressure_b": "p_b",
    "pressures_counter": "counter",
    "pressures_crc": "crc",
    "supply_msg": "SUPPLY",
    "supply_pressure": "p_supply",
    "supply_temp": "oil_temp",
    "supply_counter": "counter",
    "supply_crc": "crc",
    "status_msg": "DRIVER_STATUS",
    "status_current": "current_applied",
    "status_bits": "status_bits",
    "status_cmd_age": "cmd_age",
    "status_bad_frames": "bad_cmd_frames",
    "status_bus_off_count": "bus_off_count",
    "status_state": "state",
    "status_counter": "counter",
    "status_crc": "crc",
}

# name-map key -> (message key, decoded-dict key, SI quantity); counter/crc handled separately.
_SIGNALS: dict[str, tuple[str, str, str]] = {
    "valve_current": ("valve_cmd_msg", "current_mA", "current"),
    "valve_enable": ("valve_cmd_msg", "enable", "none"),
    "encoder_position": ("encoder_msg", "x1", "length"),
    "encoder_velocity": ("encoder_msg", "x2", "velocity"),
    "pressure_a": ("pressures_msg", "pa", "pressure"),
    "pressure_b": ("pressures_msg", "pb", "pressure"),
    "supply_pressure": ("supply_msg", "ps", "pressure"),
    "supply_temp": ("supply_msg", "oil_temp", "temperature"),
    "status_current": ("status_msg", "applied_mA", "current"),
    "status_bits": ("status_msg", "status_bits", "none"),
    "status_cmd_age": ("status_msg", "cmd_age_ms", "time_ms"),
    "status_bad_frames": ("status_msg", "bad_frames", "none"),
    "status_bus_off_count": ("status_msg", "bus_off_count", "none"),
    "status_state": ("status_msg", "state", "none"),
}
_REQUIRED = {"valve_cmd_msg", "valve_current", "encoder_msg", "encoder_position",
             "pressures_msg", "pressure_a", "pressure_b"}
_MSG_KEYS = {"valve": "valve_cmd_msg", "encoder": "encoder_msg", "pressures": "pressures_msg",
             "supply": "supply_msg", "status": "status_msg"}

# SI value = DBC value * factor, per quantity and DBC unit string ("" = already SI / mA).
_UNITS: dict[str, dict[str, float]] = {
    "length": {"": 1.0, "m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "micron": 1e-6},
    "velocity": {"": 1.0, "m/s": 1.0, "mm/s": 1e-3, "um/s": 1e-6},
    "pressure": {"": 1.0, "Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "mbar": 1e2, "psi": 6894.757293168},
    "current": {"": 1.0, "mA": 1.0, "A": 1e3, "uA": 1e-3, "µA": 1e-3},
    "temperature": {"": 1.0, "degC": 1.0, "°C": 1.0, "C": 1.0, "deg C": 1.0},
    "time_ms": {"": 1.0, "ms": 1.0, "s": 1e3},
}


class FrameError(ValueError):
    """A malformed frame of a known message; `kind` says how, as the bridge counts it: "dlc" (wrong length
    or an FD frame), "crc" (check byte), "remote" (a remote frame), "range" (a value outside its signal's range)."""

    KINDS = ("dlc", "crc", "remote", "range")

    def __init__(self, kind: str, text: str) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"FrameError kind {kind!r} is not one of {self.KINDS}")
        super().__init__(text)
        self.kind = kind


class DriverStatus(enum.IntFlag):
    """DRIVER_STATUS.status_bits (see the DBC comment)."""

    ENABLED = 0x01
    WATCHDOG = 0x02
    CURRENT_LIMIT = 0x04
    FAULT = 0x08
    BUS_OFF = 0x10
    CMD_ERROR = 0x20
    CMD_SEQ = 0x40


class DriverState(enum.IntEnum):
    """DRIVER_STATUS.state summary enum."""

    OK = 0
    DISABLED = 1
    WATCHDOG = 2
    CURRENT_LIMIT = 3
    FAULT = 4


_FAULT, _WATCHDOG = int(DriverStatus.FAULT), int(DriverStatus.WATCHDOG)
_ENABLED, _CURRENT_LIMIT = int(DriverStatus.ENABLED), int(DriverStatus.CURRENT_LIMIT)


def driver_state(bits: int) -> DriverState:
    """Summary state of a status bit field, highest priority first: FAULT, WATCHDOG, DISABLED, LIMIT, OK."""
    bits = int(bits)  # plain int operations: IntFlag arithmetic costs ~2 us per call
    if bits & _FAULT:
        return DriverState.FAULT
    if bits & _WATCHDOG:
        return DriverState.WATCHDOG
    if not bits & _ENABLED:
        return DriverState.DISABLED
    if bits & _CURRENT_LIMIT:
        return DriverState.CURRENT_LIMIT
    return DriverState.OK


def default_dbc_path() -> Path:
    """config/eha_rig.dbc next to the parameter YAML (source tree or installed share)."""
    from eha_control.config import default_params_file

    return default_params_file().parent / "eha_rig.dbc"


class _Sig:
    """One mapped signal: cantools signal, SI factor and physical limits (DBC units)."""

    __slots__ = ("factor", "hi", "hi_ok", "lo", "lo_ok", "name", "signal")

    def __init__(self, signal: Any, quantity: str) -> None:
        self.signal = signal
        self.name: str = signal.name
        unit = (signal.unit or "").strip()
        if quantity == "none":
            self.factor = 1.0
        else:
            table = _UNITS[quantity]
            if unit not in table:
                raise ValueError(f"signal {signal.name}: unit '{unit}' is not a known {quantity} unit ({list(table)})")
            self.factor = table[unit]
        raw_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
        raw_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
        a, b = sorted((raw_lo * signal.scale + signal.offset, raw_hi * signal.scale + signal.offset))
        mn, mx = signal.minimum, signal.maximum
        if mn is not None and mx is not None and mn == mx:  # Vector convention [0|0] = unspecified
            mn = mx = None
        lo = max(a, mn) if mn is not None else a
        hi = min(b, mx) if mx is not None else b
        # Round the limits inward to whole raw steps, so a saturated value encodes inside the range.
        sc, off = abs(signal.scale), signal.offset
        self.lo = math.ceil((lo - off) / sc - 1e-9) * sc + off
        self.hi = math.floor((hi - off) / sc + 1e-9) * sc + off
        self.lo_ok = self.lo - 1e-9 * sc  # decode accepts [lo_ok, hi_ok] (rounding tolerance)
        self.hi_ok = self.hi + 1e-9 * sc


class _Layout:
    """Precompiled bit layout of one DBC message: Intel-order integer signals as (name, shift, mask, sign bit).

    `unpack` does what cantools' `decode(decode_choices=False, scaling=True)` does for such a message, with the
    signals' own conversions (the codec encodes and decodes through `_Plan`, built from these fields).
    """

    __slots__ = ("fields", "length", "total_bits")

    def __init__(self, message: Any) -> None:
        self.length: int = message.length
        self.total_bits = 8 * message.length
        self.fields: list[tuple[str, int, int, int, Any, Any]] = []  # name, shift, mask, sign bit, to raw, to phys
        for sig in message.signals:
            sign = 1 << (sig.length - 1) if sig.is_signed else 0
            conv = sig.conversion
            self.fields.append((sig.name, sig.start, (1 << sig.length) - 1, sign, conv.numeric_scaled_to_raw,
                                conv.raw_to_scaled))

    @staticmethod
    def supports(message: Any) -> bool:
        """Whether every signal of `message` is an Intel-order integer field inside the payload (no multiplexing)."""
        return not message.is_multiplexed() and all(
            s.byte_order == "little_endian" and not s.is_float and s.start + s.length <= 8 * message.length
            for s in message.signals)

    def unpack(self, payload: bytes) -> dict[str, float]:
        """Physical values of every signal of a payload of the message's length."""
        word = int.from_bytes(payload, "little")
        out: dict[str, float] = {}
        for name, shift, mask, sign, _, to_phys in self.fields:
            raw = (word >> shift) & mask
            if raw & sign:
                raw -= mask + 1
            out[name] = to_phys(raw, False)
        return out


_INT_KEYS = ("status_bits", "bad_frames", "bus_off_count", "state")  # decoded keys rounded to int


class _Plan:
    """A message's encode and decode fused over its `_Layout` (built once): per mapped key the SI factor, the
    range and the bit field, so a frame is one pass over its own signals (no intermediate dict of every
    signal's value, as `_Layout.pack` / `unpack` need). Same conversions, so bit-identical to them."""

    __slots__ = ("base", "counter", "dec", "enc")

    def __init__(self, m: _Msg) -> None:
        assert m.layout is not None
        field = {f[0]: f for f in m.layout.fields}  # name -> (name, shift, mask, sign, to_raw, to_phys)
        # encode: dkey -> (factor, lo, hi, shift, mask, to_raw); the unmapped signals' defaults and a zero CRC
        # make the constant `base` word
        self.enc = {dkey: (s.factor, s.lo, s.hi, *field[s.name][1:3], field[s.name][4]) for dkey, s in m.sigs.items()}
        self.base = 0
        for name, v in m.defaults.items():
            _, shift, mask, _, to_raw, _ = field[name]
            self.base |= (int(to_raw(v)) & mask) << shift
        self.counter = field[m.counter][1:] if m.counter is not None else None
        # decode: (dkey, signal name, shift, mask, sign bit, to_phys, lo_ok, hi_ok, factor, lo, hi)
        self.dec = [(dkey, s.name, *field[s.name][1:4], field[s.name][5], s.lo_ok, s.hi_ok, s.factor, s.lo, s.hi)
                    for dkey, s in m.sigs.items()]


class _Msg:
    __slots__ = ("counter", "crc", "crc_byte", "defaults", "kind", "layout", "message", "modulo", "plan", "sigs")

    def __init__(self, kind: str, message: Any) -> None:
        self.kind = kind
        self.message = message
        self.sigs: dict[str, _Sig] = {}  # decoded key -> _Sig
        self.counter: str | None = None
        self.crc: str | None = None
        self.crc_byte = -1
        self.modulo = 16
        self.defaults: dict[str, float] = {}
        self.layout: _Layout | None = _Layout(message) if _Layout.supports(message) else None
        self.plan: _Plan | None = None  # set once sigs, counter, crc and defaults are known (RigCodec._add)


class RigCodec:
    """Encode/decode the rig's CAN frames from a DBC and a signal-name map (see `DEFAULT_NAMES`).

    `names` overrides entries of `DEFAULT_NAMES`; set an optional signal (counter, crc, velocity, ...)
    or the supply/status message to None if the rig lacks it. `crc` computes a frame's check byte from
    (frame_id, payload without the CRC byte); the CRC signal must be a byte-aligned 8-bit field.
    Encoders saturate values to the signal's range (as a sensor or DAC would); NaN raises ValueError.
    """

    def __init__(
        self,
        dbc_path: str | os.PathLike | None = None,
        names: Mapping[str, str | None] | None = None,
        crc: Callable[[int, bytes | bytearray], int] = frame_crc,
    ) -> None:
        self.dbc_path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        unknown = set(names or {}) - set(DEFAULT_NAMES)
        if unknown:
            raise ValueError(f"unknown name-map keys {sorted(unknown)}; valid keys: {sorted(DEFAULT_NAMES)}")
        self.names: dict[str, str | None] = {**DEFAULT_NAMES, **(names or {})}
        for key in _REQUIRED:
            if not self.names.get(key):
                raise ValueError(f"name-map key '{key}' is required")
        db = cantools.database.load_file(str(self.dbc_path))
        if not isinstance(db, cantools.database.can.Database):
            raise ValueError(f"{self.dbc_path}: not a CAN database (a DBC file)")
        self.db = db
        self._crc = crc
        self._msgs: dict[str, _Msg] = {}
        self._by_id: dict[tuple[int, bool], _Msg] = {}
        for kind, mkey in _MSG_KEYS.items():
            mname = self.names[mkey]
            if not mname:
                continue
            self._add(kind, mname)

    def _add(self, kind: str, mname: str) -> None:
        try:
            message = self.db.get_message_by_name(mname)
        except KeyError:
            raise ValueError(f"{self.dbc_path}: no message '{mname}' (for {kind})") from None
        m = _Msg(kind, message)
        by_name = {s.name: s for s in message.signals}

        def sig(key: str) -> Any:
            sname = self.names.get(key)
            if not sname:
                if key in _REQUIRED:
                    raise ValueError(f"name-map key '{key}' is required")
                return None
            if sname not in by_name:
                raise ValueError(f"{self.dbc_path}: message {mname} has no signal '{sname}' ({key})")
            return by_name[sname]

        for key, (mkey, dkey, quantity) in _SIGNALS.items():
            if mkey == _MSG_KEYS[kind]:
                s = sig(key)
                if s is not None:
                    m.sigs[dkey] = _Sig(s, quantity)
        cs = sig(f"{kind}_counter")
        if cs is not None:
            m.counter, m.modulo = cs.name, 1 << cs.length
        rs = sig(f"{kind}_crc")
        if rs is not None:
            if rs.length != 8 or rs.start % 8 != 0 or rs.byte_order != "little_endian":
                raise ValueError(f"CRC signal {mname}.{rs.name} must be a byte-aligned 8-bit Intel field")
            m.crc, m.crc_byte = rs.name, rs.start // 8
        mapped = {s.name for s in m.sigs.values()} | {m.counter, m.crc}
        for s in message.signals:  # unmapped signals (reserved fields of a foreign DBC) get initial/0
            if s.name not in mapped:
                lim = _Sig(s, "none")
                v = s.raw_initial * s.scale + s.offset if s.raw_initial is not None else 0.0
                m.defaults[s.name] = min(max(v, lim.lo), lim.hi)
        if m.layout is not None:
            m.plan = _Plan(m)
        self._msgs[kind] = m
        self._by_id[(message.frame_id, bool(message.is_extended_frame))] = m

    # ----- introspection -------------------------------------------------------------------
    def frame_id(self, kind: str) -> int:
        """CAN ID of message kind ('valve', 'encoder', 'pressures', 'supply', 'status')."""
        return self._msgs[kind].message.frame_id

    def has(self, kind: str, key: str | None = None) -> bool:
        """Whether the DBC/map provides message `kind` (and decoded field `key`)."""
        m = self._msgs.get(kind)
        return m is not None and (key is None or key in m.sigs)

    def resolution(self, kind: str, key: str) -> float:
        """Quantization step of decoded field `key` of `kind`, in API units (SI or mA)."""
        s = self._msgs[kind].sigs[key]
        return abs(s.signal.scale) * s.factor

    def limits(self, kind: str, key: str) -> tuple[float, float]:
        """Encodable range of decoded field `key` of `kind`, in API units."""
        s = self._msgs[kind].sigs[key]
        return s.lo * s.factor, s.hi * s.factor

    def counter_modulo(self, kind: str) -> int:
        """Rolling-counter range of `kind` (16 for a 4-bit counter)."""
        return self._msgs[kind].modulo

    def cycle_time(self, kind: str) -> float | None:
        """GenMsgCycleTime of `kind` [s], if the DBC gives one."""
        ct = self._msgs[kind].message.cycle_time
        return ct / 1000.0 if ct else None

    # ----- encoding ------------------------------------------------------------------------
    def _encode(self, kind: str, values: dict[str, float], counter: int) -> can.Message:
        m = self._msgs.get(kind)
        if m is None:
            raise KeyError(f"the DBC/name map has no '{kind}' message")
        if m.plan is not None:
            return self._encode_planned(kind, m, m.plan, values, counter)
        data: dict[str, float] = dict(m.defaults)
        for dkey, value in values.items():
            s = m.sigs.get(dkey)
            if s is None:
                continue
            v = float(value) / s.factor
            if math.isnan(v):
                raise ValueError(f"{kind}.{dkey} is NaN")
            data[s.name] = min(max(v, s.lo), s.hi)
        if m.counter is not None:
            data[m.counter] = int(counter) % m.modulo
        if m.crc is not None:
            data[m.crc] = 0
        msg = m.message
        payload = bytearray(msg.encode(data, scaling=True, padding=False, strict=False))
        if m.crc is not None:
            payload[m.crc_byte] = self._crc(msg.frame_id, payload[: m.crc_byte] + payload[m.crc_byte + 1:])
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=bool(msg.is_extended_frame),
                           data=payload, dlc=len(payload))

    def _encode_planned(self, kind: str, m: _Msg, plan: _Plan, values: dict[str, float], counter: int) -> can.Message:
        """`_encode` through the message's `_Plan` (same saturation, NaN check and conversions)."""
        word = plan.base
        enc = plan.enc
        n = 0
        for dkey, value in values.items():
            e = enc.get(dkey)
            if e is None:
                continue
            n += 1
            factor, lo, hi, shift, mask, to_raw = e
            v = float(value) / factor
            if v != v:
                raise ValueError(f"{kind}.{dkey} is NaN")
            word |= (int(to_raw(min(max(v, lo), hi))) & mask) << shift
        if n != len(enc):  # as cantools' encode: every mapped signal needs a value
            raise KeyError(f"{kind}: no value for {sorted(set(enc) - set(values))}")
        if plan.counter is not None:
            shift, mask, _, to_raw, _ = plan.counter
            word |= (int(to_raw(int(counter) % m.modulo)) & mask) << shift
        msg = m.message
        payload = bytearray(word.to_bytes(msg.length, "little"))
        if m.crc is not None:
            payload[m.crc_byte] = self._crc(msg.frame_id, payload[: m.crc_byte] + payload[m.crc_byte + 1:])
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=bool(msg.is_extended_frame),
                           data=payload, dlc=len(payload))

    def encode_valve(self, current_mA: float, counter: int, enable: bool = True) -> can.Message:
        """VALVE_CMD frame (controller -> driver)."""
        return self._encode("valve", {"current_mA": current_mA, "enable": 1 if enable else 0}, counter)

    def encode_encoder(self, x1_m: float, counter: int, x2_mps: float = 0.0) -> can.Message:
        """ENCODER frame: position x1 [m] (and velocity x2 [m/s] if the DBC has it)."""
        return self._encode("encoder", {"x1": x1_m, "x2": x2_mps}, counter)

    def encode_pressures(self, pa: float, pb: float, counter: int) -> can.Message:
        """PRESSURES frame: chamber pressures PA, PB [Pa]."""
        return self._encode("pressures", {"pa": pa, "pb": pb}, counter)

    def encode_supply(self, ps: float, counter: int, oil_temp: float = 40.0) -> can.Message:
        """SUPPLY frame: supply pressure [Pa] and oil temperature [degC]."""
        return self._encode("supply", {"ps": ps, "oil_temp": oil_temp}, counter)

    def encode_status(
        self, applied_mA: float, status_bits: int, counter: int,
        cmd_age_ms: float = 0.0, bad_frames: int = 0, bus_off_count: int = 0,
    ) -> can.Message:
        """DRIVER_STATUS frame; `state` is derived from `status_bits`; counts are sent modulo 256."""
        values = {"applied_mA": applied_mA, "status_bits": int(status_bits) & 0xFF, "cmd_age_ms": cmd_age_ms,
                  "bad_frames": int(bad_frames) % 256, "bus_off_count": int(bus_off_count) % 256,
                  "state": int(driver_state(int(status_bits)))}
        return self._encode("status", values, counter)

    # ----- decoding ------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> tuple[str, dict[str, Any]] | None:
        """(kind, fields) of a known frame, None for an unknown ID or an error frame.

        Fields are in API units; `counter` is always present (None without a counter signal).
        valve: current_mA, enable; encoder: x1, x2; pressures: pa, pb, x3 = pa - pb; supply: ps, oil_temp;
        status: applied_mA, status_bits, cmd_age_ms, bad_frames, bus_off_count, state. Optional fields
        are left out when the name map has no signal for them. Raises FrameError for a malformed frame.
        """
        if msg.is_error_frame:
            return None
        m = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if m is None:
            return None
        message = m.message
        if msg.is_remote_frame:
            raise FrameError("remote", f"{message.name}: remote frame")
        if msg.is_fd or msg.dlc != message.length or len(msg.data) != message.length:
            raise FrameError("dlc", f"{message.name}: DLC {msg.dlc} ({len(msg.data)} bytes), expected {message.length}")
        payload = bytes(msg.data)
        if m.crc is not None:
            expect = self._crc(message.frame_id, payload[: m.crc_byte] + payload[m.crc_byte + 1:])
            if payload[m.crc_byte] != expect:
                raise FrameError("crc", f"{message.name}: CRC 0x{payload[m.crc_byte]:02X}, expected 0x{expect:02X}")
        if m.plan is not None:
            out, counter = self._decode_planned(m, m.plan, payload)
        else:
            raw = message.decode(payload, decode_choices=False, scaling=True)
            out = {}
            for dkey, s in m.sigs.items():
                v = raw[s.name]
                if not (s.lo_ok <= v <= s.hi_ok):
                    raise FrameError("range", f"{message.name}.{s.name} = {v} outside [{s.lo}, {s.hi}]")
                out[dkey] = v * s.factor
            counter = int(raw[m.counter]) if m.counter is not None else None
        if "enable" in out:
            out["enable"] = bool(out["enable"])
        for dkey in _INT_KEYS:
            if dkey in out:
                out[dkey] = round(out[dkey])
        if m.kind == "pressures":
            out["x3"] = out["pa"] - out["pb"]
        out["counter"] = counter
        return m.kind, out

    @staticmethod
    def _decode_planned(m: _Msg, plan: _Plan, payload: bytes) -> tuple[dict[str, Any], int | None]:
        """The mapped signals' SI values (range-checked) and the counter of a payload, through the message's
        `_Plan`: the values cantools' decode gives, with the signals' own conversions."""
        word = int.from_bytes(payload, "little")
        out: dict[str, Any] = {}
        for dkey, name, shift, mask, sign, to_phys, lo_ok, hi_ok, factor, lo, hi in plan.dec:
            raw = (word >> shift) & mask
            if raw & sign:
                raw -= mask + 1
            v = to_phys(raw, False)
            if not (lo_ok <= v <= hi_ok):
                raise FrameError("range", f"{m.message.name}.{name} = {v} outside [{lo}, {hi}]")
            out[dkey] = v * factor
        if plan.counter is None:
            return out, None
        shift, mask, sign, _, to_phys = plan.counter
        raw = (word >> shift) & mask
        if raw & sign:
            raw -= mask + 1
        return out, int(to_phys(raw, False))
