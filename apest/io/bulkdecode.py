"""Array versions of :class:`apest.io.codec.CompiledSignal`'s decode rules, for the fast replay.

:func:`decode_array` applies one compiled signal to many frames at once (each frame
its data bytes as one little-endian ``uint64``) and gives exactly what
``sig.decode`` and ``not sig.in_range`` give frame by frame: the same shift and
mask (of the byte-swapped frame for Motorola signals), the same sign rule or IEEE
float, the same no-value codes (NaN, not counted as out of range), the same
``raw * scale + offset`` in IEEE doubles, NaN plus an out-of-range flag outside the
DBC's [min, max], and the same unit factor. :func:`decode_message` does a whole
message, multiplexers included (each signal only from the frames that carry it).
tests/test_fastreplay.py and tests/test_foreign_codec.py check both agree.
:class:`MessageIndex` finds the input message of each frame, for the bulk replay and
``apest inspect`` alike.

Every layout of a classic CAN frame (up to 8 bytes) is taken; a CAN FD message
longer than 8 bytes is not (:func:`supported`), and its replay takes the
streaming path.

>>> import numpy as np
>>> from apest.io.codec import CompiledSignal
>>> sig = CompiledSignal("v", 0, 16, False, 1 / 256, 0.0, 0.0, 250.0, 0xFB00)
>>> vals, oor = decode_array(sig, np.array([0x2000, 0xFB00, 0xFAFF], dtype=np.uint64))
>>> vals.tolist(), oor.tolist()
([32.0, nan, nan], [False, False, True])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from apest.io.codec import EFF_FLAG, CompiledSignal, InputDecoder, MessageDecoder

#: widest field the array rules take
MAX_LENGTH = 64

U64 = NDArray[np.uint64]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]
I64 = NDArray[np.int64]


def supported(sig: CompiledSignal) -> bool:
    """True if :func:`decode_array` can take this signal (and its multiplexers): a field
    within the first 8 bytes, of a message of at most 8 bytes if it is Motorola."""
    if not (1 <= sig.length <= MAX_LENGTH and sig.start >= 0 and sig.start + sig.length <= 64):
        return False
    if sig.motorola and sig.frame_bytes > 8:
        return False
    return all(supported(s) for s, _ in sig.mux)


def swapped(frames: U64, frame_bytes: int) -> U64:
    """The big-endian frame integers of messages ``frame_bytes`` long (Motorola signals)."""
    be = np.asarray(frames, dtype=np.uint64).byteswap()
    if frame_bytes < 8:
        be = be >> np.uint64(64 - 8 * frame_bytes)
    return be


def _field(sig: CompiledSignal, frames: U64, be: U64 | None) -> U64:
    src = (be if be is not None else swapped(frames, sig.frame_bytes)) if sig.motorola else frames
    raw = np.asarray(src, dtype=np.uint64) >> np.uint64(sig.start)
    if sig.length < 64:
        raw = raw & np.uint64((1 << sig.length) - 1)
    return raw


def _signed(raw_u: U64, length: int) -> I64:
    shift = np.uint64(64 - length)
    out: I64 = (raw_u << shift).view(np.int64) >> np.int64(64 - length)
    return out


def _numbers(sig: CompiledSignal, raw_u: U64) -> F64:
    """The raw field as a number (no scale): unsigned, signed or IEEE float."""
    if sig.float_bits == 32:
        return raw_u.astype(np.uint32).view(np.float32).astype(np.float64)
    if sig.float_bits == 64:
        return raw_u.view(np.float64).copy()
    if sig.signed:
        return _signed(raw_u, sig.length).astype(np.float64)
    return raw_u.astype(np.float64)


def _scaled(sig: CompiledSignal, x: F64) -> F64:
    # two separate IEEE operations, as Python's ``raw * scale + offset`` (no fused multiply-add)
    v = x * np.float64(sig.scale)
    v = v + np.float64(sig.offset)
    return v


def numbers(sig: CompiledSignal, frames: U64, be: U64 | None = None) -> F64:
    """``sig.number`` of each frame: raw * scale + offset, no rule applied."""
    return _scaled(sig, _numbers(sig, _field(sig, frames, be)))


def selected(sig: CompiledSignal, frames: U64, be: U64 | None = None) -> B:
    """``sig.selected`` of each frame: its multiplexers select it."""
    ok = np.ones(len(frames), dtype=np.bool_)
    for sel, ids in sig.mux:
        with np.errstate(invalid="ignore"):
            x = np.trunc(numbers(sel, frames, be))
        ok &= np.isin(x, np.array(sorted(ids), dtype=np.float64))
    return ok


def decode_array(sig: CompiledSignal, frames: U64, be: U64 | None = None) -> tuple[F64, B]:
    """(values, out_of_range) of ``sig`` in each frame, as ``sig.decode`` / ``not sig.in_range``.

    ``frames`` holds each frame's data bytes as a little-endian integer
    (``int.from_bytes(data, "little")``), which must fit 64 bits (classic CAN);
    ``be``, if given, the same frames byte-swapped (:func:`swapped`), for Motorola
    signals. Multiplexers are not looked at (:func:`selected`).
    """
    if not supported(sig):
        raise ValueError(f"signal {sig.name}: {sig.length}-bit field at bit {sig.start}")
    frames = np.asarray(frames, dtype=np.uint64)
    raw_u = _field(sig, frames, be)
    x = _numbers(sig, raw_u)
    if sig.float_bits:
        no_value = np.isnan(x)
        if sig.invalid:
            with np.errstate(invalid="ignore"):
                whole = (x == np.trunc(x)) & np.isin(x, np.array(sorted(sig.invalid), float))
            no_value |= whole
    elif sig.signed:
        if 0 <= sig.no_value_from < (1 << sig.length):
            no_value = raw_u == np.uint64(sig.no_value_from)
        else:
            no_value = np.zeros(raw_u.shape, dtype=np.bool_)
        if sig.invalid:
            no_value |= np.isin(_signed(raw_u, sig.length), _codes(sig.invalid, True, sig.length))
    else:
        if sig.no_value_from < (1 << sig.length):
            no_value = raw_u >= np.uint64(sig.no_value_from)
        else:
            no_value = np.zeros(raw_u.shape, dtype=np.bool_)
        if sig.invalid:
            no_value |= np.isin(raw_u, _codes(sig.invalid, False, sig.length))
    v = _scaled(sig, x)
    with np.errstate(invalid="ignore"):
        bad = (v < sig.minimum) | (v > sig.maximum)
        if sig.float_bits:
            bad |= ~np.isfinite(v)
    out_of_range = ~no_value & bad
    values = np.where(no_value | out_of_range, np.nan, v)
    if sig.factor != 1.0:
        values = values * np.float64(sig.factor)
    return values, out_of_range


def _codes(invalid: frozenset[int], signed: bool, length: int) -> NDArray[np.int64] | U64:
    """The value table's invalid raw values a field of this kind can hold, as its dtype."""
    if signed:
        lo, hi = -(1 << (length - 1)), (1 << (length - 1)) - 1
        return np.array(sorted(c for c in invalid if lo <= c <= hi), dtype=np.int64)
    return np.array(sorted(c for c in invalid if 0 <= c < (1 << length)), dtype=np.uint64)


def decode_message(
    dec: MessageDecoder, frames: U64
) -> list[tuple[int, CompiledSignal, I64 | None, F64, B]]:
    """Every target of a message in each of its frames: (store index, signal, the frames
    that carry it (None: all), values, out_of_range) as the scalar decoder gives them."""
    frames = np.asarray(frames, dtype=np.uint64)
    be = swapped(frames, dec.length) if dec.big and dec.length <= 8 else None
    out: list[tuple[int, CompiledSignal, I64 | None, F64, B]] = []
    carried: dict[tuple[tuple[CompiledSignal, frozenset[int]], ...], I64] = {}
    for col, sig in dec.targets:
        if sig.mux:
            rows = carried.get(sig.mux)
            if rows is None:
                rows = carried[sig.mux] = np.flatnonzero(selected(sig, frames, be))
            v, oor = decode_array(sig, frames[rows], None if be is None else be[rows])
            out.append((col, sig, rows, v, oor))
        else:
            v, oor = decode_array(sig, frames, be)
            out.append((col, sig, None, v, oor))
    return out


class MessageIndex:
    """Which of a decoder's input messages each frame of an array is: its index into
    :attr:`messages`, or -1 for an id no input uses (and for a CAN FD message longer
    than the 8 bytes the arrays hold).

    Ids met before (11-bit and 29-bit apart: :func:`~apest.io.codec.frame_key`) are
    mapped by bisection in a sorted table; only new ones go through the decoder's
    lookup (PGN and source-address rules included), once each.

    >>> from apest.config import load_config
    >>> from apest.engine import Engine
    >>> index = MessageIndex(Engine(load_config()).decoder)
    >>> m = index.of(np.array([0x18FF100B, 0x123]), np.array([True, False]))
    >>> [index.messages[i].name if i >= 0 else None for i in m.tolist()]
    ['EBS_WheelSpeeds', None]
    """

    def __init__(self, decoder: InputDecoder) -> None:
        self.decoder = decoder
        self.messages = decoder.messages
        self._index = {id(d): m for m, d in enumerate(self.messages)}
        self._known: dict[int, int] = {}
        self._ids = np.zeros(0, dtype=np.int64)  # the keys of _known, sorted
        self._table = np.zeros(0, dtype=np.int64)  # their message indices

    def of(self, can_id: I64, extended: B) -> I64:
        """The message index of each frame (``can_id`` and ``extended`` side by side)."""
        keys = can_id | np.where(extended, EFF_FLAG, 0)
        pos = np.searchsorted(self._ids, keys)
        if not (pos < len(self._ids)).all() or not (self._ids[pos] == keys).all():
            for key in np.unique(keys).tolist():
                self.index_of(key)
            self._ids = np.array(sorted(self._known), dtype=np.int64)
            self._table = np.array([self._known[i] for i in self._ids.tolist()], dtype=np.int64)
            pos = np.searchsorted(self._ids, keys)
        out: I64 = self._table[pos] if len(keys) else np.zeros(0, dtype=np.int64)
        return out

    def index_of(self, key: int) -> int:
        """The message a frame key decodes as (its index), or -1; cached per key."""
        m = self._known.get(key)
        if m is None:
            dec = self.decoder.lookup(key & ~EFF_FLAG, bool(key & EFF_FLAG))
            ok = dec is not None and dec.length <= 8
            m = self._known[key] = self._index[id(dec)] if ok else -1
        return m
