"""CAN frames <-> signal values, compiled once from one or more DBCs through cantools.

Decoding is the 100 Hz hot path of replay and daemon, so each configured signal is
compiled into a shift, mask, sign and scale applied to the frame as one integer:
the data bytes read little-endian for Intel signals, big-endian (the message's
length) for Motorola ones. Every layout cantools decodes compiles: Intel and
Motorola, signed, any length and start bit, IEEE floats (``SIG_VALTYPE_``),
multiplexed signals (a signal is read only from frames whose multiplexer, and the
multiplexer's own multiplexer, select it; other frames leave it as it was).
tests/test_foreign_codec.py checks random layouts against cantools' own decoder.

"No value" rules depend on the DBC (``can.semantics``; per file with ``"auto"``):

- J1939 DBCs (declared as such, or every id 29-bit, like apest's own): J1939 codes
  decode to NaN, never to numbers: unsigned raw values from 0xFB << (bits - 8) up
  for fields of 8 bits or more, 2-bit states 2 (error) and 3 (not available), 4-bit
  states 14 and 15, and 0x7FFF for signed 16-bit fields;
- every DBC: a raw value whose value-table name (``VAL_``) says error, fault,
  invalid, not available, SNA... (:func:`invalid_label`) decodes to NaN, and so does
  a NaN float; values outside the DBC's [min, max] (and infinite floats) decode to
  NaN and are counted as out of range.

Wheel speeds and pressures are converted onto km/h and bar from their unit (the
DBC's, or ``wheels.W.speed_unit`` / ``pressure_unit``).

Frames match by their id in its own space (an 11-bit id and a 29-bit id with the
same number are two messages), or, with ``match = "pgn"``, 29-bit frames by J1939
PGN whatever the priority and source address (optionally one source address only).

DBCs are read leniently, as real ones need: overlapping signals and the like are
logged once per file and message (``dbc_quirk``) instead of refusing the file.

>>> import cantools
>>> db = cantools.database.load_file(str(BUILTIN_DBC))
>>> msg = db.get_message_by_name("EBS_WheelSpeeds")
>>> sig = compile_signal(msg.get_signal_by_name("WheelSpeedFL"))
>>> sig.decode(int.from_bytes(bytes([0x00, 0x20]) + bytes(6), "little"))
32.0
>>> sig.decode(0xFB00)   # J1939 "not available"
nan
>>> invalid_label("Signal not available"), invalid_label("No error")
(True, False)
"""

from __future__ import annotations

import functools
import math
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

from apest import logsetup
from apest.config import BUILTIN_DBC, Config, ConfigError, unit_factor
from apest.core.inputs import InputName
from apest.io.layout import DbcLayout, LayoutError, cache_dir, read_dbc

NAN = math.nan
INF = math.inf

#: set in a frame key for 29-bit ids (SocketCAN's CAN_EFF_FLAG): 11-bit keys are the id
EFF_FLAG = 0x80000000


def frame_key(can_id: int, extended: bool) -> int:
    """One number per id and id space: ``0x123`` (11-bit) and ``0x80000123`` (29-bit)."""
    return can_id | EFF_FLAG if extended else can_id


def format_id(can_id: int, extended: bool) -> str:
    """``0x4B0`` for an 11-bit id, ``0x18FF100B`` for a 29-bit one (as candump writes them)."""
    return f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"


def j1939_pgn(can_id: int) -> int:
    """The PGN of a 29-bit id (PDU1 formats drop the destination byte)."""
    pgn = (can_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 0xF0:
        pgn &= 0x3FF00
    return pgn


_VALID_WORDS = re.compile(r"\b(no|without|not) ?(error|errors|fault|faults|failure)\b|\bok\b")
_INVALID_WORDS = re.compile(
    r"error|fault|fail|invalid|implausib|unavail|unknown|undefined|reserved"
    r"|not ?(available|valid|defined|plausible)|\b(err|n/?a|sna|snv|init|initial)\b"
)


def invalid_label(name: str) -> bool:
    """Whether a value-table name says the raw value is no measurement.

    Error, fault, failure, invalid, implausible, not available / valid / defined,
    unavailable, unknown, undefined, reserved, N/A, SNA, SNV, init; but not "no
    error", "without fault" or "OK" (``_`` and ``-`` count as spaces).
    """
    text = re.sub(r"[_\-.]+", " ", name.strip().lower())
    return bool(_INVALID_WORDS.search(text)) and not _VALID_WORDS.search(text)


def _f32(raw: int) -> float:
    return float(struct.unpack("<f", raw.to_bytes(4, "little"))[0])


def _f64(raw: int) -> float:
    return float(struct.unpack("<d", raw.to_bytes(8, "little"))[0])


@dataclass(frozen=True, slots=True)
class CompiledSignal:
    """One signal: raw = (frame >> start) & mask, then sign or float, no-value, scale, range.

    ``frame`` is the frame's data as one integer in the signal's byte order: read
    little-endian for Intel signals, big-endian over the message's ``frame_bytes``
    for Motorola ones (:meth:`frame_of`); ``start`` is the position of the field's
    least significant bit in that integer. ``factor`` converts the value in DBC
    units onto apest's (the range is checked before). ``mux``: the multiplexers
    that must select this signal, each with the values that do.
    """

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    no_value_from: int  # unsigned: raw values >= this are no-value codes; signed: this raw only
    motorola: bool = False
    frame_bytes: int = 8
    float_bits: int = 0  # 32 or 64: the raw bits are an IEEE float
    invalid: frozenset[int] = frozenset()  # raw values named invalid by the value table
    factor: float = 1.0
    mux: tuple[tuple[CompiledSignal, frozenset[int]], ...] = ()
    unit: str = ""

    def frame_of(self, data: bytes) -> int:
        """The frame integer this signal reads (``data`` at least ``frame_bytes`` long)."""
        if self.motorola:
            return int.from_bytes(data[: self.frame_bytes], "big")
        return int.from_bytes(data, "little")

    def raw(self, frame: int) -> int:
        return (frame >> self.start) & ((1 << self.length) - 1)

    def number(self, frame: int) -> float:
        """raw * scale + offset, with no rule applied (a multiplexer's value)."""
        raw = (frame >> self.start) & ((1 << self.length) - 1)
        x: float
        if self.float_bits:
            x = _f32(raw) if self.float_bits == 32 else _f64(raw)
        elif self.signed and raw >> (self.length - 1):
            x = raw - (1 << self.length)
        else:
            x = raw
        return x * self.scale + self.offset

    def selected(self, le: int, be: int) -> bool:
        """Whether the frame (as both integers) carries this signal (its multiplexers)."""
        return all(int(sel.number(be if sel.motorola else le)) in ids for sel, ids in self.mux)

    def _value(self, frame: int) -> tuple[float, int]:
        """(value in DBC units, status): 0 a value, 1 no value, 2 out of range."""
        raw = (frame >> self.start) & ((1 << self.length) - 1)
        if self.float_bits:
            x = _f32(raw) if self.float_bits == 32 else _f64(raw)
            if x != x:
                return NAN, 1
            if self.invalid and float(x).is_integer() and int(x) in self.invalid:
                return NAN, 1
            v = x * self.scale + self.offset
            if v < self.minimum or v > self.maximum or v - v != 0.0:
                return NAN, 2
            return v, 0
        if self.signed:
            if raw == self.no_value_from:
                return NAN, 1
            if raw >> (self.length - 1):
                raw -= 1 << self.length
        elif raw >= self.no_value_from:
            return NAN, 1
        if self.invalid and raw in self.invalid:
            return NAN, 1
        v = raw * self.scale + self.offset
        if v < self.minimum or v > self.maximum:
            return NAN, 2
        return v, 0

    def decode(self, frame: int) -> float:
        """Physical value of the frame's bits; NaN for a no-value code or out of range."""
        if self.float_bits or self.invalid:
            v = self._value(frame)[0]
        else:  # the common case, inline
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
        return v * self.factor if self.factor != 1.0 else v

    def in_range(self, frame: int) -> bool:
        """False only for a value outside the DBC's range (no-value codes are in range)."""
        return self._value(frame)[1] != 2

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


def _position(sig: Any, frame_bytes: int) -> int:
    """The field's least significant bit in the frame integer of its byte order."""
    if sig.byte_order == "little_endian":
        return int(sig.start)
    start = int(sig.start)
    network_msb = 8 * (start // 8) + 7 - start % 8  # bit 0 = MSB of byte 0
    return 8 * frame_bytes - network_msb - int(sig.length)


def compile_signal(
    sig: Any,
    message: Any = None,
    *,
    j1939: bool = True,
    factor: float = 1.0,
    unit: str | None = None,
) -> CompiledSignal:
    """Compile a signal of ``message`` (a DBC layout's or cantools'; its length and
    multiplexers; None: a classic 8-byte frame, no multiplexing). ``j1939``: apply the
    J1939 no-value codes."""
    frame_bytes = int(message.length) if message is not None else 8
    where = f"signal {sig.name}" + (f" of {message.name}" if message is not None else "")
    start = _position(sig, frame_bytes)
    if sig.length < 1 or start < 0 or start + sig.length > 8 * frame_bytes:
        raise ConfigError(f"{where}: does not fit in a {frame_bytes}-byte frame")
    float_bits = 0
    if sig.is_float:
        if sig.length not in (32, 64):
            raise ConfigError(f"{where}: a {sig.length}-bit float (only 32 and 64 exist)")
        float_bits = sig.length
    lo = sig.minimum if sig.minimum is not None else -INF
    hi = sig.maximum if sig.maximum is not None else INF
    choices = sig.choices or {}
    invalid = frozenset(int(raw) for raw, name in choices.items() if invalid_label(str(name)))
    nv = _no_value_from(sig.length, sig.is_signed) if j1939 and not float_bits else -1
    if nv == -1 and not sig.is_signed:
        nv = 1 << sig.length  # no raw value reaches it
    mux: list[tuple[CompiledSignal, frozenset[int]]] = []
    if message is not None:
        s, seen = sig, {sig.name}
        while s.multiplexer_signal is not None and s.multiplexer_ids:
            sel = message.get_signal_by_name(s.multiplexer_signal)
            if sel.name in seen or sel.is_float:
                raise ConfigError(f"{where}: unsupported multiplexer {sel.name}")
            seen.add(sel.name)
            mux.append((compile_signal(sel, message, j1939=False), frozenset(s.multiplexer_ids)))
            s = sel
    return CompiledSignal(
        name=sig.name,
        start=start,
        length=int(sig.length),
        signed=bool(sig.is_signed),
        scale=float(sig.scale),
        offset=float(sig.offset),
        minimum=float(lo),
        maximum=float(hi),
        no_value_from=nv,
        motorola=sig.byte_order != "little_endian",
        frame_bytes=frame_bytes,
        float_bits=float_bits,
        invalid=invalid,
        factor=float(factor),
        mux=tuple(mux),
        unit=(sig.unit or "") if unit is None else unit,
    )


# -- loading DBC files ------------------------------------------------------------------


@dataclass
class DbcFile:
    """One DBC's layout (:mod:`apest.io.layout`, cached) and what it says about itself."""

    path: Path
    db: DbcLayout
    warned: set[str] = field(default_factory=set)

    @property
    def declares_j1939(self) -> bool:
        """``BA_ "ProtocolType" "J1939"`` or a message with ``VFrameFormat`` J1939PG."""
        return self.db.declares_j1939

    @property
    def all_extended(self) -> bool:
        """Every message has a 29-bit id (apest's own DBCs, most truck DBCs)."""
        return self.db.all_extended

    @property
    def quirks(self) -> dict[str, str]:
        """Message name -> what cantools' strict check says about it (overlaps, ...)."""
        return self.db.quirks

    def is_j1939(self, semantics: str) -> bool:
        """Whether J1939's no-value codes apply to this file's signals."""
        if semantics != "auto":
            return semantics == "j1939"
        return self.declares_j1939 or self.all_extended


@functools.lru_cache(maxsize=32)
def _load(path: str, _mtime_ns: int, _size: int) -> DbcFile:
    try:
        return DbcFile(Path(path), read_dbc(path, cache_dir()))
    except LayoutError as exc:
        raise ConfigError(str(exc)) from None


def _file_key(path: str | Path) -> tuple[str, int, int]:
    """The path, modification time and size of a DBC (the in-process caches' key: an
    edited file is read again)."""
    try:
        st = Path(path).stat()
    except FileNotFoundError:
        raise ConfigError(f"DBC file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"cannot load DBC {path}: {exc.strerror or exc}") from None
    return str(path), st.st_mtime_ns, st.st_size


def load_dbc_file(path: str | Path) -> DbcFile:
    """Load a DBC's layout leniently (quirks kept, not fatal), from the layout cache
    when it holds this file's (:mod:`apest.io.layout`); cached per file and version in
    the process too."""
    return _load(*_file_key(path))


@functools.lru_cache(maxsize=32)
def _cantools(path: str, _mtime_ns: int, _size: int) -> Any:
    import cantools

    try:
        return cantools.database.load_file(path, strict=False)
    except Exception as exc:  # cantools raises many types for a bad file
        raise ConfigError(f"cannot load DBC {path}: {exc}") from None


def load_dbc(path: Any) -> Any:
    """The cantools database of a DBC file (for encoding and decoding whole messages
    by cantools; apest's own decoding needs only :func:`load_dbc_file`'s layout)."""
    return _cantools(*_file_key(path))


def _config_key(store_name: str) -> str:
    """The config key that maps a store input: inputs.X or wheels.W.speed/pressure."""
    name = InputName.parse(store_name)
    if name.wheel is not None:
        return f"wheels.{name.wheel}.{name.kind}"
    return f"inputs.{store_name}"


def role_label(store_name: str) -> str:
    """How an operator calls an input: ``FL speed``, ``abs_active``."""
    name = InputName.parse(store_name)
    return store_name if name.wheel is None else f"{name.wheel} {name.kind}"


class PlainField(NamedTuple):
    """A plain signal's constants (Intel, not multiplexed, an integer field), which
    :meth:`InputDecoder.decode_message` unpacks in its loop instead of calling
    :meth:`CompiledSignal.decode`: the same arithmetic, about a quarter less of the frame's
    decode time (most signals of most DBCs are plain)."""

    slot: int  # the index in the signal store
    start: int
    mask: int
    sign_bit: int  # 0: unsigned
    no_value: int  # unsigned: raw values from this up; signed: this raw only
    scale: float
    offset: float
    minimum: float
    maximum: float
    factor: float
    invalid: frozenset[int]

    @classmethod
    def of(cls, index: int, s: CompiledSignal) -> PlainField:
        sign_bit = 1 << (s.length - 1) if s.signed else 0
        return cls(index, s.start, (1 << s.length) - 1, sign_bit, s.no_value_from, s.scale,
                   s.offset, s.minimum, s.maximum, s.factor, s.invalid)  # fmt: skip


def decode_plain(
    fields: tuple[PlainField, ...], frame: int, t: float, values: list[float], times: list[float]
) -> tuple[int, bool]:
    """:meth:`CompiledSignal.decode` of each plain field of ``frame`` into the store
    lists, inlined; returns how many had no value and whether any was out of range."""
    missing = 0
    oor = False
    for i, start, mask, sign_bit, no_value, scale, offset, lo, hi, factor, invalid in fields:
        raw = (frame >> start) & mask
        times[i] = t
        if sign_bit:
            if raw == no_value:
                values[i] = NAN
                missing += 1
                continue
            if raw & sign_bit:
                raw -= sign_bit << 1
        elif raw >= no_value:
            values[i] = NAN
            missing += 1
            continue
        if invalid and raw in invalid:
            values[i] = NAN
            missing += 1
            continue
        v = raw * scale + offset
        if v < lo or v > hi:
            values[i] = NAN
            oor = True
        else:
            values[i] = v * factor if factor != 1.0 else v
    return missing, oor


@dataclass(frozen=True, slots=True)
class MessageDecoder:
    """Where one input message's configured signals go in the signal store."""

    name: str
    length: int
    targets: tuple[tuple[int, CompiledSignal], ...]  # (store index, signal)
    frame_id: int = 0
    extended: bool = True
    #: any signal (or multiplexer) reads the frame big-endian
    big: bool = False
    #: the targets as the scalar decoder runs them: plain Intel ones, then the others
    plain: tuple[PlainField, ...] = ()
    special: tuple[tuple[int, CompiledSignal], ...] = ()
    #: a CAN FD message (the DBC says so, or it is longer than 8 bytes): only CAN FD
    #: frames carry it, and a CAN FD frame carries no classic message
    fd: bool = False

    @classmethod
    def of(
        cls,
        name: str,
        length: int,
        targets: Iterable[tuple[int, CompiledSignal]],
        frame_id: int = 0,
        extended: bool = True,
        fd: bool = False,
    ) -> MessageDecoder:
        ts = tuple(targets)
        is_plain = [not s.motorola and not s.mux and not s.float_bits for _, s in ts]
        plain = tuple(PlainField.of(i, s) for (i, s), p in zip(ts, is_plain, strict=True) if p)
        special = tuple(t for t, p in zip(ts, is_plain, strict=True) if not p)
        big = any(s.motorola or any(m.motorola for m, _ in s.mux) for _, s in ts)
        return cls(name, length, ts, frame_id, extended, big, plain, special, fd or length > 8)


@dataclass(frozen=True, slots=True)
class Role:
    """One configured input as the decoder found it (for ``apest inspect`` and errors)."""

    store_name: str
    key: str  # the config key: wheels.FL.speed, inputs.abs_active
    ref: str  # "Message.Signal"
    message: str
    frame_id: int
    extended: bool
    unit: str  # apest's unit after conversion (km/h, bar) or the DBC's for other inputs
    dbc_unit: str
    dbc: Path
    j1939: bool
    by_pgn: bool = False  # matched by PGN (``can.match = "pgn"``), not by id

    @property
    def label(self) -> str:
        return role_label(self.store_name)

    @property
    def id_text(self) -> str:
        """``0x4B0``, ``0x18FF100B``, or ``PGN 0xFE6E`` when matched by PGN."""
        if self.by_pgn:
            return f"PGN 0x{j1939_pgn(self.frame_id):04X}"
        return format_id(self.frame_id, self.extended)

    @property
    def where(self) -> str:
        """``WHL_SPD.WHL_SPD_FL (0x4B0)``."""
        return f"{self.ref} ({self.id_text})"


@dataclass(slots=True)
class DecodeCounters:
    """What the decoder saw: counted, never fatal."""

    decoded: int = 0
    unknown_id: int = 0
    short_dlc: int = 0
    out_of_range: int = 0
    missing_values: int = 0
    fd_mismatch: int = 0  # a CAN FD frame of a classic message's id, or the reverse

    @property
    def errors(self) -> int:
        """Frames that failed to decode (for APEST_Status.DecodeErrors)."""
        return self.short_dlc + self.out_of_range + self.fd_mismatch

    def as_dict(self) -> dict[str, int]:
        """The counters by name, in the order of the name (the reports list them so)."""
        return {k: getattr(self, k) for k in sorted(COUNTER_FIELDS)}

    def set_all(self, row: list[int]) -> None:
        """Set every counter from a row in :data:`COUNTER_FIELDS` order."""
        for k, v in zip(COUNTER_FIELDS, row, strict=True):
            setattr(self, k, v)


#: the counters in the order a row of them is kept (the bulk replay's per-tick arrays)
COUNTER_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(DecodeCounters))


def _unit_of(
    store_name: str, sig: Any, config: Config, key: str, ref: str
) -> tuple[float, str, str]:
    """(factor onto apest's unit, that unit, the DBC's unit) of an input signal."""
    name = InputName.parse(store_name)
    kind = name.wheel_kind
    dbc_unit = (sig.unit or "").strip()
    if kind is None or name.wheel is None:
        return 1.0, dbc_unit, dbc_unit
    wc = config.wheels[name.wheel]
    override = wc.speed_unit if kind == "speed" else wc.pressure_unit
    unit = override or dbc_unit
    target = "km/h" if kind == "speed" else "bar"
    known = "km/h, m/s, mph" if kind == "speed" else "bar, mbar, kPa, MPa, psi"
    if not unit:
        raise ConfigError(
            f'{key} = "{ref}": the DBC gives no unit; set {key}_unit (one of {known})'
        )
    factor = unit_factor(kind, unit)
    if factor is None:
        raise ConfigError(
            f'{key} = "{ref}": unit "{unit}" is not a {kind} unit apest knows ({known});'
            f" if the DBC's unit is wrong, set {key}_unit"
        )
    return factor, target, dbc_unit


class InputDecoder:
    """Decodes input frames into a signal store, as the configuration maps them."""

    def __init__(self, config: Config, store_index: Mapping[str, int]) -> None:
        files = [load_dbc_file(p) for p in config.dbc_paths()]
        self.files = files
        self.match_pgn = config.can.match == "pgn"
        self.source_address = config.can.source_address
        semantics = config.can.semantics
        if semantics == "auto" and self.match_pgn:
            semantics = "j1939"  # PGN matching is J1939 whatever the file says
        refs: dict[str, str] = {n: r for n, r in config.inputs.items() if r}
        for w, wc in config.wheels.items():
            refs[str(InputName("speed", w))] = wc.speed
            refs[str(InputName("pressure", w))] = wc.pressure
        by_msg: dict[str, tuple[Any, list[tuple[int, CompiledSignal]]]] = {}
        self.input_message: dict[str, str] = {}
        self.roles: dict[str, Role] = {}
        for name, ref in refs.items():
            if name not in store_index:
                continue
            msg_name, _, sig_name = ref.partition(".")
            key = _config_key(name)
            f, msg = self._find(files, msg_name, key, ref)
            try:
                sig = msg.get_signal_by_name(sig_name)
            except KeyError:
                raise ConfigError(
                    f'{key} = "{ref}": message {msg_name} has no signal {sig_name}'
                ) from None
            j1939 = f.is_j1939(semantics)
            factor, unit, dbc_unit = _unit_of(name, sig, config, key, ref)
            try:
                cs = compile_signal(sig, msg, j1939=j1939, factor=factor, unit=unit)
            except ConfigError as exc:
                raise ConfigError(f'{key} = "{ref}": {exc}') from None
            by_msg.setdefault(msg_name, (msg, []))[1].append((store_index[name], cs))
            self.input_message[name] = msg_name
            ext = bool(msg.is_extended_frame)
            self.roles[name] = Role(
                store_name=name,
                key=key,
                ref=ref,
                message=msg_name,
                frame_id=msg.frame_id,
                extended=ext,
                unit=unit,
                dbc_unit=dbc_unit,
                dbc=f.path,
                j1939=j1939,
                by_pgn=self.match_pgn and ext,
            )
            if msg_name in f.quirks and msg_name not in f.warned:
                f.warned.add(msg_name)
                logsetup.warning(
                    "dbc_quirk", dbc=str(f.path), message=msg_name, problem=f.quirks[msg_name]
                )
        for f in files:  # quirks of messages apest does not read matter less: debug only
            others = sorted(set(f.quirks) - f.warned - {"*"})
            if others and "*" not in f.warned:
                f.warned.add("*")
                logsetup.debug("dbc_quirks_in_unused_messages", dbc=str(f.path), messages=others)
        self._ext: dict[int, MessageDecoder] = {}  # by id, or by PGN when matching PGNs
        self._std: dict[int, MessageDecoder] = {}
        self.input_ids: list[int] = []
        #: the 11-bit and the 29-bit ones among :attr:`input_ids` (receive filters)
        self.standard_ids: list[int] = []
        self.extended_ids: list[int] = []
        for msg_name, (msg, targets) in by_msg.items():
            ext = bool(msg.is_extended_frame)
            table = self._ext if ext else self._std
            match_key = j1939_pgn(msg.frame_id) if self.match_pgn and ext else msg.frame_id
            if match_key in table:
                other = table[match_key].name
                what = (
                    f"PGN 0x{match_key:05X}"
                    if self.match_pgn and ext
                    else f"id {format_id(match_key, ext)}"
                )
                hint = 'with can.match = "pgn" each input message needs its own PGN'
                raise ConfigError(
                    f"inputs come from {other} and {msg_name}, which share {what}"
                    + (f": {hint}" if self.match_pgn and ext else "")
                )
            table[match_key] = MessageDecoder.of(
                msg_name, msg.length, targets, msg.frame_id, ext, bool(msg.is_fd)
            )
            self.input_ids.append(msg.frame_id)
            (self.extended_ids if ext else self.standard_ids).append(msg.frame_id)
        self.counters = DecodeCounters()
        #: frames decoded per input message, to name the ones never seen
        self.seen: dict[str, int] = {m: 0 for m in by_msg}

    @staticmethod
    def _find(files: list[DbcFile], msg_name: str, key: str, ref: str) -> tuple[DbcFile, Any]:
        found = []
        for f in files:
            try:
                found.append((f, f.db.get_message_by_name(msg_name)))
            except KeyError:
                continue
        if not found:
            where = ", ".join(str(f.path) for f in files)
            raise ConfigError(f'{key} = "{ref}": no message {msg_name} in {where}')
        if len(found) > 1:
            where = " and ".join(str(f.path) for f, _ in found)
            raise ConfigError(f'{key} = "{ref}": message {msg_name} is defined in both {where}')
        return found[0]

    @property
    def messages(self) -> list[MessageDecoder]:
        """Every input message's decoder."""
        return [*self._ext.values(), *self._std.values()]

    def lookup(self, can_id: int, extended: bool = True) -> MessageDecoder | None:
        if not extended:
            return self._std.get(can_id)
        if self.match_pgn:
            if self.source_address >= 0 and (can_id & 0xFF) != self.source_address:
                return None
            return self._ext.get(j1939_pgn(can_id))
        return self._ext.get(can_id)

    def decode(
        self,
        can_id: int,
        data: bytes,
        t: float,
        values: list[float],
        times: list[float],
        extended: bool = True,
        fd: bool = False,
    ) -> str | None:
        """Write the frame's signals into the store lists; return a problem, or None.

        Problems: ``"unknown_id"`` (not an input), ``"fd_mismatch"`` (a CAN FD frame
        of a classic message, or a classic frame of a CAN FD one: ignored whole),
        ``"short_dlc"`` (frame shorter than the message: ignored whole),
        ``"out_of_range"`` (a value outside its DBC range: that signal becomes
        missing). A multiplexed signal that the frame does not carry keeps its value
        and time. Bytes past the message's length are not read.
        """
        dec = self.lookup(can_id, extended)
        if dec is None:
            self.counters.unknown_id += 1
            return "unknown_id"
        return self.decode_message(dec, data, t, values, times, fd)

    def decode_message(
        self,
        dec: MessageDecoder,
        data: bytes,
        t: float,
        values: list[float],
        times: list[float],
        fd: bool = False,
    ) -> str | None:
        """:meth:`decode` of a frame whose message :meth:`lookup` found already."""
        c = self.counters
        if fd is not dec.fd:
            c.fd_mismatch += 1
            return "fd_mismatch"
        if len(data) < dec.length:
            c.short_dlc += 1
            return "short_dlc"
        self.seen[dec.name] += 1
        frame = int.from_bytes(data, "little")
        problem = None
        missing, oor = decode_plain(dec.plain, frame, t, values, times)
        if missing:
            c.missing_values += missing
        if oor:
            problem = "out_of_range"
        if dec.special:
            be = int.from_bytes(data[: dec.length], "big") if dec.big else 0
            for i, sig in dec.special:
                if sig.mux and not sig.selected(frame, be):
                    continue
                f = be if sig.motorola else frame
                v = sig.decode(f)
                if v != v:
                    if not sig.in_range(f):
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

    def role_report(self) -> dict[str, dict[str, Any]]:
        """Per configured input (``FL speed``, ``abs_active``): where it comes from and how
        many frames of its message were decoded (the replay report's ``inputs``)."""
        return {
            r.label: {
                "key": r.key,
                "signal": r.ref,
                "id": r.id_text,
                "unit": r.unit,
                "frames": self.seen.get(r.message, 0),
            }
            for r in self.roles.values()
        }


class OutputEncoder:
    """apest's own frames from dbc/apest.dbc: per-wheel estimates and the status."""

    def __init__(self, config: Config, wheels: Iterable[str]) -> None:
        db = load_dbc_file(BUILTIN_DBC).db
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


__all__ = [
    "COUNTER_FIELDS",
    "EFF_FLAG",
    "CompiledSignal",
    "DbcFile",
    "DecodeCounters",
    "InputDecoder",
    "MessageDecoder",
    "OutputEncoder",
    "Role",
    "compile_signal",
    "format_id",
    "frame_key",
    "invalid_label",
    "j1939_pgn",
    "load_dbc",
    "load_dbc_file",
]
