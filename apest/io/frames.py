"""candump ``-l`` log lines: the one text format apest writes and its fastest reader.

A line looks like ``(1700000000.000000) can0 18FF100B#0102030405060708``: a
timestamp in seconds, the interface, the id in hex (8 digits = 29-bit extended,
3 digits = 11-bit standard) and the data bytes in hex. CAN FD frames use ``##``
followed by a flags nibble (``18FF100B##1`` + up to 64 bytes: ``fd=True``); remote
frames end in ``R``.

>>> line = format_line(1.5, "can0", 0x18FF100B, bytes([1, 2]), extended=True)
>>> line
'(1.500000) can0 18FF100B#0102'
>>> parse_line(line)
Frame(t=1.5, channel='can0', can_id=419368971, extended=True, data=b'\\x01\\x02')
>>> parse_line("(2.0) can0 123##1" + "00" * 12).fd
True
"""

from __future__ import annotations

from typing import NamedTuple


class Frame(NamedTuple):
    """One received CAN data frame, as every log reader and the live listener yield it.

    ``fd``: a CAN FD frame (0 to 64 bytes); it is decoded only as a message its DBC
    declares CAN FD (docs/vehicles.md).
    """

    t: float
    channel: str
    can_id: int
    extended: bool
    data: bytes
    fd: bool = False

    def __repr__(self) -> str:  # ``fd`` only when it is set: most frames are classic
        fd = ", fd=True" if self.fd else ""
        return (
            f"Frame(t={self.t!r}, channel={self.channel!r}, can_id={self.can_id!r}, "
            f"extended={self.extended!r}, data={self.data!r}{fd})"
        )


#: the data lengths a CAN FD frame can have (ISO 11898-1: DLC 0-8, then 9-15)
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))


def fd_length_problem(size: int) -> str | None:
    """Why ``size`` bytes cannot be a CAN FD frame, or None.

    >>> fd_length_problem(12), fd_length_problem(13)
    (None, '13 data bytes: not a CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64)')
    """
    if size in FD_LENGTHS:
        return None
    return f"{size} data bytes: not a CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64)"


class LogLineError(ValueError):
    """A log line that is not a CAN data frame; the message says why."""


def format_line(
    t: float, channel: str, can_id: int, data: bytes, *, extended: bool = True, fd: bool = False
) -> str:
    """One candump ``-l`` line (without the newline); ``fd``: a CAN FD frame (``##0``)."""
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({t:.6f}) {channel} {ident}#{'#0' if fd else ''}{data.hex().upper()}"


_HEX = "0123456789abcdefABCDEF"
_DECIMAL = "0123456789."
#: the error-frame flag candump writes above a 29-bit id (CAN_ERR_FLAG in linux/can.h)
_ERR_FLAG = 0x20000000


def is_hex(text: str) -> bool:
    """True if ``text`` is a non-empty run of ASCII hex digits (no sign, no ``_``).

    >>> is_hex("18FF100B"), is_hex("1_F"), is_hex("-1F"), is_hex("")
    (True, False, False, False)
    """
    return bool(text) and text.isascii() and not text.strip(_HEX)


def parse_seconds(text: str) -> float:
    """Parse a plain ``digits[.digits]`` timestamp; raise ValueError otherwise.

    Stricter than :func:`float`, which also takes ``nan``, ``1e3``, ``1_0`` and
    non-ASCII digits.

    >>> parse_seconds("1700000000.250000")
    1700000000.25
    """
    if not text or not text.isascii() or text.strip(_DECIMAL) or text.count(".") > 1:
        raise ValueError(f"bad timestamp {text!r}")
    if text == ".":
        raise ValueError(f"bad timestamp {text!r}")
    return float(text)


def parse_line(line: str) -> Frame:
    """Parse one candump ``-l`` line; raise :class:`LogLineError` naming the problem."""
    parts = line.split()
    if len(parts) < 3:
        raise LogLineError("expected '(timestamp) interface id#data'")
    stamp, channel, body = parts[0], parts[1], parts[2]
    if len(stamp) < 3 or stamp[0] != "(" or stamp[-1] != ")":
        raise LogLineError(f"bad timestamp {stamp!r}")
    try:
        t = parse_seconds(stamp[1:-1])
    except ValueError:
        raise LogLineError(f"bad timestamp {stamp!r}") from None
    ident, sep, payload = body.partition("#")
    if not sep:
        raise LogLineError(f"no '#' in frame {body!r}")
    fd = payload.startswith("#")
    if fd:  # ##<flags nibble><data>
        if len(payload) < 2 or payload[1] not in _HEX:
            raise LogLineError(f"bad CAN FD flags in {body!r}")
        payload = payload[2:]
    elif payload.upper().startswith("R"):
        raise LogLineError("remote frame (carries no data)")
    if len(ident) not in (3, 8):
        raise LogLineError(f"bad id {ident!r}: need 3 or 8 hex digits")
    if not is_hex(ident):
        raise LogLineError(f"bad hex in {body!r}")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    if extended and can_id & _ERR_FLAG:
        raise LogLineError("error frame (bus error report, not data)")
    if extended and can_id >= 1 << 29:
        raise LogLineError(f"id {ident} has remote or reserved bits set")
    if not extended and can_id > 0x7FF:
        raise LogLineError(f"id {ident} is more than 11 bits")
    if "_" in payload and not fd:
        # classic frame with a raw DLC of 9..15 (candump's len8_dlc): 8 data bytes
        payload, _, raw_dlc = payload.partition("_")
        if len(payload) != 16 or len(raw_dlc) != 1 or raw_dlc not in "9ABCDEFabcdef":
            raise LogLineError(f"bad raw DLC suffix in {body!r}")
    try:
        data = bytes.fromhex(payload)
    except ValueError:
        raise LogLineError(f"bad hex in {body!r}") from None
    if fd:
        if (problem := fd_length_problem(len(data))) is not None:
            raise LogLineError(problem)
        return Frame(t, channel, can_id, extended, data, True)
    if len(data) > 8:
        raise LogLineError(f"{len(data)} data bytes: more than classic CAN's 8")
    return Frame(t, channel, can_id, extended, data)
