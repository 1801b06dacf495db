"""Packing raw signal values into the contract's 8-byte frames, many at a time.

The layout comes from ``dbc/apest.dbc`` through cantools (start bit, length,
signedness); packing is vectorised with numpy because a 25-minute log has 600 000
frames. ``tests/test_sim_frames.py`` checks every message against
``cantools.Message.encode``. Bits no signal covers are sent as 1 (docs/interface.md).

>>> p = packer("EBS_Driver")
>>> import numpy as np
>>> raws = {s: np.array([0]) for s in p.signals}
>>> raws["BrakeSwitch"] = np.array([1])
>>> p.pack(raws)[0].hex()
'000001fcffffffff'
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

#: the four input messages, in the order each 10 ms period sends them
INPUT_MESSAGES: tuple[str, ...] = (
    "EBS_WheelSpeeds",
    "EBS_BrakePressures",
    "EBS_Driver",
    "EBS_Vehicle",
)


@dataclass(frozen=True)
class Field:
    name: str
    start: int
    length: int
    signed: bool
    scale: float


@dataclass(frozen=True)
class Packer:
    """Packs raw integers into one message's frames."""

    name: str
    frame_id: int
    fields: tuple[Field, ...]

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    @property
    def unused_mask(self) -> int:
        used = 0
        for f in self.fields:
            used |= ((1 << f.length) - 1) << f.start
        return ~used & 0xFFFF_FFFF_FFFF_FFFF

    def pack(self, raws: dict[str, IntArray]) -> list[bytes]:
        """One frame's 8 bytes per sample; ``raws`` holds each signal's raw integers."""
        word = np.full(len(next(iter(raws.values()))), self.unused_mask, dtype=np.uint64)
        for f in self.fields:
            raw = np.asarray(raws[f.name], dtype=np.int64)
            lo, hi = (
                (-(1 << (f.length - 1)), (1 << (f.length - 1)) - 1)
                if f.signed
                else (
                    0,
                    (1 << f.length) - 1,
                )
            )
            if raw.size and (raw.min() < lo or raw.max() > hi):
                raise ValueError(f"{self.name}.{f.name}: raw value out of range")
            bits = (raw & ((1 << f.length) - 1)).astype(np.uint64)
            word |= bits << np.uint64(f.start)
        blob = word.astype("<u8").tobytes()
        return [blob[i : i + 8] for i in range(0, len(blob), 8)]


@cache
def database() -> Any:
    """The contract's DBC, as shipped in the package (same file as ``dbc/apest.dbc``)."""
    import cantools

    text = (resources.files("apest") / "data" / "apest.dbc").read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc")


@cache
def packer(message: str) -> Packer:
    """The :class:`Packer` of one message of the DBC (little-endian signals only)."""
    msg = database().get_message_by_name(message)
    fields = []
    for s in msg.signals:
        if s.byte_order != "little_endian":
            raise ValueError(f"{message}.{s.name}: only little-endian signals are supported")
        fields.append(Field(s.name, int(s.start), int(s.length), bool(s.is_signed), float(s.scale)))
    return Packer(message, int(msg.frame_id), tuple(fields))
