"""A DBC's layout as plain data, read through cantools once and then from a cache.

apest needs from a DBC only where each signal sits and what its numbers mean: the
messages' ids, lengths and cycle times, each signal's bits, byte order, sign,
scale, offset, range, unit, value table and multiplexers, and what the file says
about itself (J1939 or not, the quirks cantools tolerated). Reading a DBC through
cantools costs the daemon's start a tenth to a sixth of its time to READY=1 and
about 3 MB for good (cantools' modules and its objects; docs/performance.md), so that layout
is kept as JSON in a cache file named by the DBC's SHA-256, and a later start with
the same file and apest version reads it back without importing cantools.

The cache lives in ``$APEST_CACHE_DIR`` if set (``off``: no cache), else systemd's
``$CACHE_DIRECTORY`` (the unit's ``CacheDirectory=apest``), else
``$XDG_CACHE_HOME/apest`` or ``~/.cache/apest``. It is only ever a shortcut: a cache
file that cannot be read, is not apest's JSON of this version and this DBC, or is
not the user's own, is ignored and written again (atomically), and a cache
directory that cannot be written leaves the DBC read through cantools at each
start; neither is an error.

The classes carry cantools' attribute names for what apest reads (``frame_id``,
``is_extended_frame``, ``byte_order``, ``multiplexer_ids``, ...), so the codec
compiles a signal of either.

>>> import pathlib, tempfile
>>> from apest.config import BUILTIN_DBC
>>> cache = pathlib.Path(tempfile.mkdtemp())
>>> layout = read_dbc(BUILTIN_DBC, cache)  # through cantools, then cached
>>> msg = layout.get_message_by_name("EBS_WheelSpeeds")
>>> hex(msg.frame_id), msg.length, [s.name for s in msg.signals][:2]
('0x18ff100b', 8, ['WheelSpeedFL', 'WheelSpeedFR'])
>>> read_dbc(BUILTIN_DBC, cache) == layout  # from the cache
True
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from apest import __version__

#: the cache files' format; a change of it, or of apest's version, makes new files
FORMAT = 1
#: the environment variable that names the cache directory (``off``: no cache)
CACHE_ENV = "APEST_CACHE_DIR"


class LayoutError(ValueError):
    """A DBC that cannot be read: one line naming the file."""


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as cantools reads it from the DBC (cantools' attribute names)."""

    name: str
    start: int
    length: int
    byte_order: str  # "little_endian" (Intel) or "big_endian" (Motorola)
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str | None
    choices: dict[int, str] | None
    multiplexer_signal: str | None
    multiplexer_ids: tuple[int, ...] | None


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One message: its id, length, rate and signals."""

    name: str
    frame_id: int
    is_extended_frame: bool
    length: int
    is_fd: bool
    cycle_time: int | None
    protocol: str | None
    signals: tuple[SignalLayout, ...]

    def get_signal_by_name(self, name: str) -> SignalLayout:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)


@dataclass(frozen=True, slots=True)
class DbcLayout:
    """A whole DBC: its messages and what it says about itself."""

    messages: tuple[MessageLayout, ...]
    #: ``BA_ "ProtocolType" "J1939"``, or a message with ``VFrameFormat`` J1939PG
    declares_j1939: bool
    #: message name -> what cantools' strict check says about it (overlaps, ...)
    quirks: dict[str, str]

    @property
    def all_extended(self) -> bool:
        """Every message has a 29-bit id (apest's own DBCs, most truck DBCs)."""
        return bool(self.messages) and all(m.is_extended_frame for m in self.messages)

    def get_message_by_name(self, name: str) -> MessageLayout:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(name)


def _signal(s: Any) -> SignalLayout:
    choices = s.choices
    ids = s.multiplexer_ids
    return SignalLayout(
        name=str(s.name),
        start=int(s.start),
        length=int(s.length),
        byte_order=str(s.byte_order),
        is_signed=bool(s.is_signed),
        is_float=bool(s.is_float),
        scale=s.scale,
        offset=s.offset,
        minimum=s.minimum,
        maximum=s.maximum,
        unit=s.unit,
        choices=None if not choices else {int(k): str(v) for k, v in choices.items()},
        multiplexer_signal=s.multiplexer_signal,
        multiplexer_ids=None if ids is None else tuple(int(i) for i in ids),
    )


def parse_dbc(path: str | Path) -> DbcLayout:
    """Read a DBC through cantools, leniently as real ones need: a message that fails
    cantools' strict check (overlapping signals and the like) is kept, its problem
    noted in :attr:`DbcLayout.quirks`."""
    import cantools

    try:
        db: Any = cantools.database.load_file(str(path), strict=False)
    except FileNotFoundError:
        raise LayoutError(f"DBC file not found: {path}") from None
    except Exception as exc:  # cantools raises many types for a bad file
        raise LayoutError(f"cannot load DBC {path}: {exc}") from None
    quirks: dict[str, str] = {}
    for msg in db.messages:
        try:
            msg.refresh(strict=True)
        except Exception as exc:  # cantools.database.Error: overlaps, signals too long
            quirks[msg.name] = str(exc)
            msg.refresh(strict=False)
    attrs = getattr(getattr(db, "dbc", None), "attributes", None) or {}
    protocol = attrs.get("ProtocolType")
    declared = (protocol is not None and str(protocol.value).upper() == "J1939") or any(
        m.protocol == "j1939" for m in db.messages
    )
    messages = tuple(
        MessageLayout(
            name=str(m.name),
            frame_id=int(m.frame_id),
            is_extended_frame=bool(m.is_extended_frame),
            length=int(m.length),
            is_fd=bool(m.is_fd),
            cycle_time=m.cycle_time,
            protocol=m.protocol,
            signals=tuple(_signal(s) for s in m.signals),
        )
        for m in db.messages
    )
    return DbcLayout(messages, declared, quirks)


def to_json(layout: DbcLayout) -> dict[str, Any]:
    """The layout as JSON-ready data (choices' keys become strings)."""
    return {
        "declares_j1939": layout.declares_j1939,
        "quirks": layout.quirks,
        "messages": [
            {
                **{k: getattr(m, k) for k in MessageLayout.__slots__ if k != "signals"},
                "signals": [
                    {
                        **{k: getattr(s, k) for k in SignalLayout.__slots__},
                        "choices": None
                        if s.choices is None
                        else {str(k): v for k, v in s.choices.items()},
                    }
                    for s in m.signals
                ],
            }
            for m in layout.messages
        ],
    }


def _typed(doc: Mapping[str, Any], key: str, *types: type) -> Any:
    v = doc[key]
    if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
        raise ValueError(f"{key}: {type(v).__name__}")
    return v


def from_json(doc: Mapping[str, Any]) -> DbcLayout:
    """:func:`to_json`'s data back; ValueError (or KeyError, TypeError) if it is not."""
    num, opt_num = (int, float), (int, float, type(None))
    opt_str = (str, type(None))
    messages = []
    for m in _typed(doc, "messages", list):
        signals = []
        for s in _typed(m, "signals", list):
            choices = _typed(s, "choices", dict, type(None))
            ids = _typed(s, "multiplexer_ids", list, type(None))
            signals.append(
                SignalLayout(
                    name=_typed(s, "name", str),
                    start=_typed(s, "start", int),
                    length=_typed(s, "length", int),
                    byte_order=_typed(s, "byte_order", str),
                    is_signed=_typed(s, "is_signed", bool),
                    is_float=_typed(s, "is_float", bool),
                    scale=_typed(s, "scale", *num),
                    offset=_typed(s, "offset", *num),
                    minimum=_typed(s, "minimum", *opt_num),
                    maximum=_typed(s, "maximum", *opt_num),
                    unit=_typed(s, "unit", *opt_str),
                    choices=None
                    if choices is None
                    else {int(k): str(v) for k, v in choices.items()},
                    multiplexer_signal=_typed(s, "multiplexer_signal", *opt_str),
                    multiplexer_ids=None if ids is None else tuple(int(i) for i in ids),
                )
            )
        messages.append(
            MessageLayout(
                name=_typed(m, "name", str),
                frame_id=_typed(m, "frame_id", int),
                is_extended_frame=_typed(m, "is_extended_frame", bool),
                length=_typed(m, "length", int),
                is_fd=_typed(m, "is_fd", bool),
                cycle_time=_typed(m, "cycle_time", int, type(None)),
                protocol=_typed(m, "protocol", *opt_str),
                signals=tuple(signals),
            )
        )
    quirks = _typed(doc, "quirks", dict)
    return DbcLayout(
        tuple(messages),
        _typed(doc, "declares_j1939", bool),
        {str(k): str(v) for k, v in quirks.items()},
    )


def cache_dir(env: Mapping[str, str] | None = None) -> Path | None:
    """Where the cache lives (module doc); None: no cache."""
    env = os.environ if env is None else env
    given = env.get(CACHE_ENV)
    if given is not None:
        return None if given.strip().lower() in ("", "off", "none", "0") else Path(given)
    systemd = env.get("CACHE_DIRECTORY")  # several, colon-separated: apest's is the first
    if systemd:
        return Path(systemd.split(":")[0])
    xdg = env.get("XDG_CACHE_HOME")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "apest"
    home = env.get("HOME")
    return Path(home) / ".cache" / "apest" if home else None


def _read_cache(path: Path, digest: str) -> DbcLayout | None:
    """The cached layout, or None: no file, not the user's own, or not this version's
    layout of this DBC (the reason is not worth a message: the DBC is read again)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    try:
        with os.fdopen(fd, "rb") as fh:
            if os.fstat(fh.fileno()).st_uid != os.getuid():
                return None  # another user's file could say anything
            doc = json.loads(fh.read().decode("utf-8"))
        if (doc["format"], doc["apest"], doc["sha256"]) != (FORMAT, __version__, digest):
            return None
        return from_json(doc["layout"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _write_cache(path: Path, digest: str, layout: DbcLayout) -> None:
    """Write the cache file atomically (a temporary file renamed over it); OSError if
    the directory cannot take it."""
    doc = {"format": FORMAT, "apest": __version__, "sha256": digest, "layout": to_json(layout)}
    data = json.dumps(doc, separators=(",", ":")).encode()
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_dbc(path: str | Path, directory: Path | None) -> DbcLayout:
    """The DBC's layout: from the cache in ``directory`` (:func:`cache_dir`; None: no
    cache) if it holds this file's, else through cantools (then cached). Raises
    :class:`LayoutError` for a file that cannot be read."""
    if directory is None:
        return parse_dbc(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise LayoutError(f"DBC file not found: {path}") from None
    except OSError as exc:
        raise LayoutError(f"cannot load DBC {path}: {exc.strerror or exc}") from None
    digest = hashlib.sha256(data).hexdigest()
    cached = directory / f"dbc-{digest[:32]}.json"
    layout = _read_cache(cached, digest)
    if layout is None:
        layout = parse_dbc(path)
        try:
            if hashlib.sha256(Path(path).read_bytes()).hexdigest() == digest:
                _write_cache(cached, digest, layout)  # not if the file changed meanwhile
        except OSError:  # an unwritable cache: no cache, not an error
            pass
    return layout


__all__ = [
    "CACHE_ENV",
    "DbcLayout",
    "LayoutError",
    "MessageLayout",
    "SignalLayout",
    "cache_dir",
    "from_json",
    "parse_dbc",
    "read_dbc",
    "to_json",
]
