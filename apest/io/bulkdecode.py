"""Array versions of :class:`apest.io.codec.CompiledSignal`'s decode rules, for the fast replay.

:func:`decode_array` applies one compiled signal to many frames at once (each frame
its data bytes as one little-endian ``uint64``) and gives exactly what
``sig.decode`` and ``not sig.in_range`` give frame by frame: the same shift and
mask, the same sign rule, the same J1939 no-value codes (NaN, not counted as out
of range), the same ``raw * scale + offset`` in IEEE doubles, and NaN plus an
out-of-range flag outside the DBC's [min, max]. tests/test_fastreplay.py checks
both agree on every raw value of each field width.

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

from apest.io.codec import CompiledSignal

#: widest field the array rules take (a 64-bit signed field would overflow int64)
MAX_LENGTH = 63

U64 = NDArray[np.uint64]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def supported(sig: CompiledSignal) -> bool:
    """True if :func:`decode_array` can take this signal (fields up to 63 bits)."""
    return 1 <= sig.length <= MAX_LENGTH and sig.start >= 0 and sig.start + sig.length <= 64


def decode_array(sig: CompiledSignal, frames: U64) -> tuple[F64, B]:
    """(values, out_of_range) of ``sig`` in each frame, as ``sig.decode`` / ``not sig.in_range``.

    ``frames`` holds each frame's data bytes as a little-endian integer
    (``int.from_bytes(data, "little")``), which must fit 64 bits (classic CAN).
    """
    if not supported(sig):
        raise ValueError(f"signal {sig.name}: {sig.length}-bit field at bit {sig.start}")
    frames = np.asarray(frames, dtype=np.uint64)
    raw_u = (frames >> np.uint64(sig.start)) & np.uint64((1 << sig.length) - 1)
    raw = raw_u.astype(np.int64)
    if sig.signed:
        if 0 <= sig.no_value_from < (1 << sig.length):
            no_value = raw == sig.no_value_from
        else:
            no_value = np.zeros(raw.shape, dtype=np.bool_)
        negative = (raw >> (sig.length - 1)) != 0
        raw = np.where(negative, raw - (1 << sig.length), raw)
    elif sig.no_value_from < (1 << sig.length):
        no_value = raw >= sig.no_value_from
    else:
        no_value = np.zeros(raw.shape, dtype=np.bool_)
    # two separate IEEE operations, as Python's ``raw * scale + offset`` (no fused multiply-add)
    v = raw.astype(np.float64) * np.float64(sig.scale)
    v = v + np.float64(sig.offset)
    with np.errstate(invalid="ignore"):
        out_of_range = ~no_value & ((v < sig.minimum) | (v > sig.maximum))
    values = np.where(no_value | out_of_range, np.nan, v)
    return values, out_of_range
