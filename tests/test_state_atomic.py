"""A state save is atomic: a save that fails part-way leaves the old file whole, and a
reader never sees a partial file (apest/daemon/state.py).

The checks do not assume how :meth:`StateFile.save` writes: every file it opens for
writing (``open``, ``io.open``, ``os.fdopen``, ``os.write``) is wrapped, so that

* a *fault* makes the write fail half-way, or ``fsync``, ``os.replace`` or
  ``os.rename`` raise, as a full disk, an I/O error or a crash between the steps
  would; the save must raise, and ``state.json`` must still be the old file, byte
  for byte, loading as ``restored``;
* a *spy* reads ``state.json`` at every step of a save (each piece of every write,
  every fsync, before and after every rename) and finds the old document or the new
  one, whole, every time.

A plain ``open(path, "wb").write(data)`` fails both: it empties the file first.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from apest.daemon.state import StateFile

FP = "fp-of-this-config"
OLD = {"FL": {"count": 3.0, "estimate": 0.4, "var": 0.01}}
NEW = {
    "FL": {"count": 9.0, "estimate": 0.52, "var": 0.002},
    "RR": {"count": 2.0, "estimate": 0.31, "var": 0.03},
}

_open, _io_open, _fdopen, _os_write = builtins.open, io.open, os.fdopen, os.write
_fsync, _replace, _rename = os.fsync, os.replace, os.rename


class _Writer:
    """A file opened for writing whose writes go in small pieces, ``step()`` between
    them; with ``fail_after`` set, the write raises ENOSPC after that many bytes."""

    def __init__(self, fh: Any, step: Callable[[], None], fail_after: int | None) -> None:
        self._fh, self._step, self._fail_after = fh, step, fail_after
        self._written = 0

    def write(self, data: bytes | str) -> int:
        for i in range(0, len(data), 16):
            if self._fail_after is not None and self._written >= self._fail_after:
                self._fh.flush()
                raise OSError(errno.ENOSPC, "No space left on device (injected)")
            piece = data[i : i + 16]
            self._fh.write(piece)
            self._fh.flush()
            self._written += len(piece)
            self._step()
        return len(data)

    def __enter__(self) -> _Writer:
        return self

    def __exit__(self, *exc: object) -> None:
        self._fh.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)


def _writing(mode: str) -> bool:
    return any(c in mode for c in "wax+")


def _instrument(
    monkeypatch: pytest.MonkeyPatch, step: Callable[[], None], fault: str | None
) -> None:
    """Wrap every way of writing a file, and the steps after it, as described above."""
    fail_after = 40 if fault == "write" else None

    def opener(real: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            fh = real(file, mode, *args, **kwargs)
            return _Writer(fh, step, fail_after) if _writing(mode) else fh

        return wrapped

    def os_write(fd: int, data: bytes) -> int:
        if fail_after is not None:
            _os_write(fd, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, "No space left on device (injected)")
        n = _os_write(fd, data)
        step()
        return n

    def failing(name: str, real: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            step()
            if fault == name:
                raise OSError(errno.EIO, f"{name} failed (injected)")
            out = real(*args, **kwargs)
            step()
            return out

        return wrapped

    monkeypatch.setattr(builtins, "open", opener(_open))
    monkeypatch.setattr(io, "open", opener(_io_open))
    monkeypatch.setattr(os, "fdopen", opener(_fdopen))
    monkeypatch.setattr(os, "write", os_write)
    monkeypatch.setattr(os, "fsync", failing("fsync", _fsync))
    monkeypatch.setattr(os, "replace", failing("replace", _replace))
    monkeypatch.setattr(os, "rename", failing("replace", _rename))


def _wheels_on_disk(path: Path) -> object:
    """The wheels of the document at ``path``, read with the real ``open``; raises if
    the file is not one whole document."""
    with _io_open(path, "rb") as fh:
        doc = json.loads(fh.read().decode("utf-8"))
    assert isinstance(doc, dict) and doc["fingerprint"] == FP
    return doc["wheels"]


def _temporaries(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name != "state.json")


@pytest.fixture
def saved(tmp_path: Path) -> Iterator[StateFile]:
    f = StateFile(tmp_path)
    f.save(OLD, FP)
    yield f


@pytest.mark.parametrize("fault", ["write", "fsync", "replace"])
def test_a_save_that_fails_part_way_leaves_the_old_file_whole(
    saved: StateFile, monkeypatch: pytest.MonkeyPatch, fault: str
) -> None:
    before = saved.path.read_bytes()
    with monkeypatch.context() as m:
        _instrument(m, lambda: None, fault)
        with pytest.raises(OSError, match="injected"):
            saved.save(NEW, FP)
    assert saved.path.read_bytes() == before
    res = StateFile(saved.dir).load(FP)
    assert res.outcome == "restored" and res.wheels == OLD
    assert _temporaries(saved.dir) == []  # the failed save cleaned up after itself


def test_a_reader_never_sees_a_partial_file(
    saved: StateFile, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[object] = []

    def look() -> None:
        try:
            seen.append(_wheels_on_disk(saved.path))
        except Exception as exc:  # a partial or empty file: what the test is for
            seen.append(f"not a whole document: {exc!r}")

    with monkeypatch.context() as m:
        _instrument(m, look, None)
        saved.save(NEW, FP)
        saved.save(OLD, FP)
    assert len(seen) >= 10  # the spy did look, at many steps of both saves
    assert all(s in (OLD, NEW) for s in seen), [s for s in seen if s not in (OLD, NEW)]
    assert OLD in seen and NEW in seen  # it saw the first save land, then the second
    assert _wheels_on_disk(saved.path) == OLD
    assert _temporaries(saved.dir) == []


def test_the_fault_injection_reaches_a_plain_write(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The wrappers above do catch a non-atomic write (so the tests can fail)."""
    path = tmp_path / "state.json"
    path.write_text(json.dumps({"fingerprint": FP, "wheels": OLD}))
    seen: list[str] = []

    def look() -> None:
        try:
            _wheels_on_disk(path)
        except ValueError:
            seen.append("partial")

    with monkeypatch.context() as m:
        _instrument(m, look, None)
        with open(path, "w") as fh:  # the plain write under test
            fh.write(json.dumps({"fingerprint": FP, "wheels": NEW}))
    assert "partial" in seen
    with monkeypatch.context() as m:
        _instrument(m, lambda: None, "write")
        with pytest.raises(OSError, match="injected"), open(path, "w") as fh:
            fh.write(json.dumps({"fingerprint": FP, "wheels": NEW}))
    with pytest.raises(ValueError):
        _wheels_on_disk(path)
