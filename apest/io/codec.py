"""CAN frames <-> signal values, compiled once from a DBC through cantools.

Decoding is the 100 Hz hot path of replay and daemon, so each configured signal is
compiled into a shift, mask, sign and scale applied to the frame as one integer
(Intel byte order; Motorola signals fall back to cantools' own decoder). J1939
"no value" codes decode to NaN, never to numbers: unsigned raw values from
0xFB << (bits - 8) up for fields of 8 bits or more, 2-bit states 2 (error) and 3
(not available), 4-bit states 14 and 15, and 0x7FFF for signed 16-bit fields.
Values outside the DBC's [min, max] also decode to NaN and are counted.

Frames match by exact 29-bit id, or, with ``match = "pgn"``, by J1939 PGN
whatever the priority and source address (optionally one source address only).

>>> import cantools
>>> db = cantools.database.load_file(str(BUILTIN_DBC))
>>> msg = db.get_message_by_name("EBS_WheelSpeeds")
>>> sig = compile_signal(msg.get_signal_by_name("WheelSpeedFL"))
>>> sig.decode(int.from_bytes(bytes([0x00, 0x20]) + bytes(6), "little"))
32.0
>>> sig.decode(0xFB00)   # J1939 "not available"
nan
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from apest.config import BUILTIN_DBC, Config, ConfigError

NAN = math.nan


def j1939_pgn(can_id: int) -> int:
    """The PGN of a 29-bit id (PDU1 formats drop the destination byte)."""
    pgn = (can_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 0xF0:
        pgn &= 0x3FF00
    return pgn


@dataclass(frozen=True, slots=True)
class CompiledSignal:
    """One Intel-order signal: raw = (frame >> start) & mask, then sign, no-value, scale."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    no_value_from: int  # unsigned: raw values >= this are no-value codes; signed: this raw only

    def raw(self, frame: int) -> int:
        return (frame >> self.start) & ((1 << self.length) - 1)

    def decode(self, frame: int) -> float:
        """Physical value of the frame's bits; NaN for a no-value code or out of range."""
        raw = (frame >> self.start) & ((1 << self.length) - 1)
        if self.signed:
            if raw == self.no_value_from:
                return NAN
            if raw >> (self.length - 1):
                raw -= 1 << self.length
        elif raw >= self.no_value_from:
            return NAN
        v = raw * self.scale + self.offset
        if v < self.minimum or v > self.maximum:
            return NAN
        return v

    def in_range(self, frame: int) -> bool:
        raw = (frame >> self.start) & ((1 << self.length) - 1)
        if self.signed:
            if raw == self.no_value_from:
                return True  # a no-value code is not an out-of-range value
            if raw >> (self.length - 1):
                raw -= 1 << self.length
        elif raw >= self.no_value_from:
            return True
        v = raw * self.scale + self.offset
        return self.minimum <= v <= self.maximum

    def encode(self, value: float | None) -> int:
        """Raw bits placed at the signal's position; None sends the no-value code."""
        mask = (1 << self.length) - 1
        if value is None or value != value:
            raw = mask if not self.signed else (1 << (self.length - 1)) - 1
        else:
            raw = round((value - self.offset) / self.scale)
            lo, hi = self.raw_limits()
            raw = min(max(raw, lo), hi) & mask
        return raw << self.start

    def raw_limits(self) -> tuple[int, int]:
        lo = math.ceil((self.minimum - self.offset) / self.scale - 1e-9)
        hi = math.floor((self.maximum - self.offset) / self.scale + 1e-9)
        return lo, hi


def _no_value_from(length: int, signed: bool) -> int:
    if signed:
        return 0x7FFF if length == 16 else -1  # only 16-bit signed fields have a code
    if length == 2:
        return 2
    if length == 4:
        return 14
    if length >= 8:
        return 0xFB << (length - 8)
    return 1 << length


def compile_signal(sig: Any) -> CompiledSignal:
    """Compile a cantools signal (Intel byte order only)."""
    if sig.byte_order != "little_endian":
        raise ConfigError(f"signal {sig.name}: big-endian (Motorola) signals are not supported")
    lo = sig.minimum if sig.minimum is not None else -math.inf
    hi = sig.maximum if sig.maximum is not None else math.inf
    return CompiledSignal(
        sig.name,
        sig.start,
        sig.length,
        sig.is_signed,
        float(sig.scale),
        float(sig.offset),
        float(lo),
        float(hi),
        _no_value_from(sig.length, sig.is_signed),
    )


def load_dbc(path: Any) -> Any:
    import cantools

    try:
        return cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError:
        raise ConfigError(f"DBC file not found: {path}") from None
    except Exception as exc:  # cantools raises many types for a bad file
        raise ConfigError(f"cannot load DBC {path}: {exc}") from None


def _config_key(store_name: str) -> str:
    """The config key that maps a store input: inputs.X or wheels.W.speed/pressure."""
    kind, _, wheel = store_name.partition("_")
    if kind in ("speed", "pressure"):
        return f"wheels.{wheel}.{kind}"
    return f"inputs.{store_name}"


@dataclass(frozen=True, slots=True)
class MessageDecoder:
    """Where one input message's configured signals go in the signal store."""

    name: str
    length: int
    targets: tuple[tuple[int, CompiledSignal], ...]  # (store index, signal)


class DecodeCounters:
    """What the decoder saw: counted, never fatal."""

    __slots__ = ("decoded", "missing_values", "out_of_range", "short_dlc", "unknown_id")

    def __init__(self) -> None:
        self.decoded = 0
        self.unknown_id = 0
        self.short_dlc = 0
        self.out_of_range = 0
        self.missing_values = 0

    @property
    def errors(self) -> int:
        """Frames that failed to decode (for APEST_Status.DecodeErrors)."""
        return self.short_dlc + self.out_of_range

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}


class InputDecoder:
    """Decodes input frames into a signal store, as the configuration maps them."""

    def __init__(self, config: Config, store_index: Mapping[str, int]) -> None:
        db = load_dbc(config.dbc_path())
        self.match_pgn = config.can.match == "pgn"
        self.source_address = config.can.source_address
        refs: dict[str, str] = {n: r for n, r in config.inputs.items() if r}
        for w, wc in config.wheels.items():
            refs[f"speed_{w}"] = wc.speed
            refs[f"pressure_{w}"] = wc.pressure
        by_msg: dict[str, list[tuple[int, CompiledSignal]]] = {}
        self.input_message: dict[str, str] = {}
        for name, ref in refs.items():
            if name not in store_index:
                continue
            msg_name, _, sig_name = ref.partition(".")
            key = _config_key(name)
            try:
                msg = db.get_message_by_name(msg_name)
            except KeyError:
                raise ConfigError(
                    f'{key} = "{ref}": no message {msg_name} in {config.dbc_path()}'
                ) from None
            try:
                sig = msg.get_signal_by_name(sig_name)
            except KeyError:
                raise ConfigError(
                    f'{key} = "{ref}": message {msg_name} has no signal {sig_name}'
                ) from None
            by_msg.setdefault(msg_name, []).append((store_index[name], compile_signal(sig)))
            self.input_message[name] = msg_name
        self._by_key: dict[int, MessageDecoder] = {}
        self.input_ids: list[int] = []
        for msg_name, targets in by_msg.items():
            msg = db.get_message_by_name(msg_name)
            match_key = j1939_pgn(msg.frame_id) if self.match_pgn else msg.frame_id
            if match_key in self._by_key:
                other = self._by_key[match_key].name
                what = f"PGN 0x{match_key:05X}" if self.match_pgn else f"id 0x{match_key:08X}"
                raise ConfigError(
                    f"inputs come from {other} and {msg_name}, which share {what}: "
                    'with can.match = "pgn" each input message needs its own PGN'
                )
            self._by_key[match_key] = MessageDecoder(msg_name, msg.length, tuple(targets))
            self.input_ids.append(msg.frame_id)
        self.counters = DecodeCounters()
        #: frames decoded per input message, to name the ones never seen
        self.seen: dict[str, int] = {m: 0 for m in by_msg}

    def lookup(self, can_id: int) -> MessageDecoder | None:
        if self.match_pgn:
            if self.source_address >= 0 and (can_id & 0xFF) != self.source_address:
                return None
            return self._by_key.get(j1939_pgn(can_id))
        return self._by_key.get(can_id)

    def decode(
        self, can_id: int, data: bytes, t: float, values: list[float], times: list[float]
    ) -> str | None:
        """Write the frame's signals into the store lists; return a problem, or None.

        Problems: ``"unknown_id"`` (not an input), ``"short_dlc"`` (frame shorter
        than the message: ignored whole), ``"out_of_range"`` (a value outside its
        DBC range: that signal becomes missing).
        """
        c = self.counters
        dec = self.lookup(can_id)
        if dec is None:
            c.unknown_id += 1
            return "unknown_id"
        if len(data) < dec.length:
            c.short_dlc += 1
            return "short_dlc"
        self.seen[dec.name] += 1
        frame = int.from_bytes(data, "little")
        problem = None
        for i, sig in dec.targets:
            v = sig.decode(frame)
            if v != v:
                if not sig.in_range(frame):
                    problem = "out_of_range"
                else:
                    c.missing_values += 1
            values[i] = v
            times[i] = t
        if problem:
            c.out_of_range += 1
        else:
            c.decoded += 1
        return problem


class OutputEncoder:
    """apest's own frames from dbc/apest.dbc: per-wheel estimates and the status."""

    def __init__(self, config: Config, wheels: Iterable[str]) -> None:
        db = load_dbc(BUILTIN_DBC)
        prio, sa = config.can.output_priority, config.can.output_source_address
        self.estimates: dict[str, tuple[int, int, dict[str, CompiledSignal]]] = {}
        for w in wheels:
            try:
                msg = db.get_message_by_name(f"APEST_Estimate{w}")
            except KeyError:
                raise ConfigError(
                    f"wheels.{w}: dbc/apest.dbc has no APEST_Estimate{w} message for it"
                ) from None
            self.estimates[w] = self._compile(msg, prio, sa)
        self.status = self._compile(db.get_message_by_name("APEST_Status"), prio, sa)

    @staticmethod
    def _compile(msg: Any, prio: int, sa: int) -> tuple[int, int, dict[str, CompiledSignal]]:
        used = 0
        sigs = {}
        for s in msg.signals:
            cs = compile_signal(s)
            sigs[s.name] = cs
            used |= ((1 << cs.length) - 1) << cs.start
        unused = ((1 << (8 * msg.length)) - 1) & ~used  # sent as 1 (docs/interface.md)
        can_id = (prio << 26) | (msg.frame_id & 0x03FFFF00) | sa
        return can_id, unused, sigs

    @property
    def output_ids(self) -> list[int]:
        return [e[0] for e in self.estimates.values()] + [self.status[0]]

    @staticmethod
    def _pack(
        spec: tuple[int, int, dict[str, CompiledSignal]], values: Mapping[str, float | None]
    ) -> tuple[int, bytes]:
        can_id, bits, sigs = spec
        for name, v in values.items():
            bits |= sigs[name].encode(v)
        return can_id, bits.to_bytes(8, "little")

    def estimate(self, wheel: str, values: Mapping[str, float | None]) -> tuple[int, bytes]:
        return self._pack(self.estimates[wheel], values)

    def status_frame(self, values: Mapping[str, float | None]) -> tuple[int, bytes]:
        return self._pack(self.status, values)
