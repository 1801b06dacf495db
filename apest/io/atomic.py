"""A user's files are never lost: outputs are checked before the work and written atomically.

:func:`check_outputs` runs before a command does anything long. It refuses, with one
line (:class:`OutputError`), an output that is one of the command's inputs or
another of its outputs, however it is spelled (``./x``, ``../d/x``, a symbolic or a
hard link: compared by device and inode once a file exists, by real path before),
an output whose directory is missing, not a directory or not writable (tried by
creating a file in it), an existing directory or read-only file in an output's
place, and a name whose ending is not one the output writes. ``-`` is standard
output where the output allows it.

:class:`AtomicOutput` writes to a temporary file beside the target and renames it
over the target (:func:`os.replace`) only when everything was written, so an error
or an interrupt leaves the old file as it was, and never a half-written one. A
symbolic link is written through (the file it points to is replaced, the link
stays); an existing device or pipe (``/dev/null``) is written directly. With
``compress=True`` a name ending in ``.gz``, ``.xz`` or ``.bz2`` is compressed so,
as apest's log readers read them.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> log = d / "drive.log"
>>> _ = log.write_text("(1.000000) can0 123#01\\n")
>>> try:
...     check_outputs([Output("--json", f"{d}/./drive.log")], [("the log", log)])
... except OutputError as exc:
...     print(str(exc).replace(str(d), "D"))
--json D/./drive.log is the log D/drive.log: writing it would destroy it
>>> with AtomicOutput(d / "r.json") as fh:
...     _ = fh.write("{}")
>>> (d / "r.json").read_text(), sorted(p.name for p in d.iterdir())
('{}', ['drive.log', 'r.json'])
"""

from __future__ import annotations

import bz2
import contextlib
import gzip
import io
import lzma
import os
import secrets
import stat
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, cast

#: the name that means standard output (or input)
STDIO = "-"
#: name endings compressed on the way out (``compress=True``), as the log readers read them
COMPRESSED = {".gz": "gzip", ".xz": "xz", ".bz2": "bzip2"}


class OutputError(ValueError):
    """An output that must not or cannot be written: one line for the user."""


@dataclass(frozen=True)
class Output:
    """One output a command will write: its option (for the message) and its path.

    ``suffixes`` are the name endings it may have (lower case; ``""``: no extension;
    none: any name), and ``what`` says in the message what is written there;
    ``stdout`` allows ``-``; ``compressed`` lets the name end in :data:`COMPRESSED`
    after one of ``suffixes``.
    """

    option: str
    path: str | Path | None
    suffixes: tuple[str, ...] = ()
    what: str = ""
    stdout: bool = False
    compressed: bool = False


def is_stdio(path: str | Path | None) -> bool:
    """Whether ``path`` is ``-`` (standard input or output)."""
    return path is not None and str(path) == STDIO


def _identity(path: str | Path) -> tuple[Any, ...]:
    """What makes two spellings the same file: its device and inode if it exists
    (links of either kind included), else its real path."""
    try:
        st = os.stat(path)
    except OSError:
        return ("path", os.path.realpath(path))
    return ("inode", st.st_dev, st.st_ino)


def _ending_ok(out: Output) -> bool:
    name = Path(str(out.path)).name.lower()
    if not out.suffixes:
        return True
    if out.compressed:
        for ending in COMPRESSED:
            if name.endswith(ending):
                name = name.removesuffix(ending)
                break
    return any(name.endswith(s) if s else "." not in name for s in out.suffixes)


def _endings(out: Output) -> str:
    """``.csv or .parquet``; ``.log or .txt, or no extension (each also ...)``."""
    named = [s for s in out.suffixes if s]
    text = ", ".join(named[:-1]) + (" or " if len(named) > 1 else "") + named[-1]
    if "" in out.suffixes:
        text += ", or have no extension"
    if out.compressed:
        *few, last = COMPRESSED
        text += f" (add {', '.join(few)} or {last} to compress it)"
    return text


def _probe(directory: Path) -> str | None:
    """None if a file can be created in ``directory``; else why not."""
    name = directory / f".apest-probe-{secrets.token_hex(6)}"
    try:
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None


def _check_one(out: Output) -> None:
    shown = f"{out.option} {out.path}"
    if is_stdio(out.path):
        if not out.stdout:
            raise OutputError(f"{out.option} -: this output cannot go to stdout; name a file")
        return
    if "\x00" in str(out.path):
        raise OutputError(f"{out.option}: a file name cannot hold a NUL character")
    if not _ending_ok(out):
        what = f"{out.what}; " if out.what else ""
        raise OutputError(f"{shown}: {what}the name must end in {_endings(out)}")
    real = Path(os.path.realpath(out.path))  # type: ignore[arg-type]
    if real.is_dir():
        raise OutputError(f"{shown} is a directory; name a file in it")
    parent = real.parent
    if not parent.exists():
        raise OutputError(f"{shown}: no such directory {_near(out.path, parent)}")
    if not parent.is_dir():
        raise OutputError(f"{shown}: {_near(out.path, parent)} is not a directory")
    if real.exists():
        if not real.is_file():
            return  # a device or a pipe (/dev/null): written directly, nothing to replace
        if not os.access(real, os.W_OK):
            raise OutputError(f"{shown} is read-only; apest does not replace it")
    why = _probe(parent)
    if why is not None:
        raise OutputError(f"{shown}: cannot write in {_near(out.path, parent)} ({why})")


def _near(given: str | Path | None, parent: Path) -> str:
    """The directory as the user wrote it, when the name has one; else its real path."""
    head = os.path.dirname(str(given))
    return head or str(parent)


def check_outputs(
    outputs: Sequence[Output], inputs: Iterable[tuple[str, str | Path | None]] = ()
) -> None:
    """Refuse (:class:`OutputError`) an output that would destroy an input or another
    output, or that cannot be written; see the module doc. ``inputs`` are
    ``(what, path)`` pairs, e.g. ``("the log", "drive.log")``; None entries are skipped."""
    taken = [o for o in outputs if o.path is not None and str(o.path) != ""]
    for out in taken:
        _check_one(out)
    known = [  # an input that does not exist is the command's own error, not this one
        (_identity(p), what, p)
        for what, p in inputs
        if p is not None and not is_stdio(p) and os.path.exists(p)
    ]
    for out in taken:
        if is_stdio(out.path):
            continue
        ident = _identity(out.path)  # type: ignore[arg-type]
        for other, what, p in known:
            if ident == other:
                raise OutputError(
                    f"{out.option} {out.path} is {what} {p}: writing it would destroy it"
                )
    stdio = [o.option for o in taken if is_stdio(o.path)]
    if len(stdio) > 1:
        raise OutputError(f"{' and '.join(stdio)} both go to stdout; name a file for one")
    seen: dict[tuple[Any, ...], Output] = {}
    for out in taken:
        if is_stdio(out.path):
            continue
        ident = _identity(out.path)  # type: ignore[arg-type]
        if ident in seen:
            first = seen[ident]
            raise OutputError(
                f"{first.option} {first.path} and {out.option} {out.path} are the same file"
            )
        seen[ident] = out


class AtomicOutput:
    """A file written whole or not at all: a temporary file beside ``path``, renamed over
    it by :meth:`commit` (or by leaving the ``with`` block normally), removed by
    :meth:`abort` (or by an exception). ``-`` writes to standard output.

    ``binary`` gives a byte stream (``file``); else text in ``encoding``. With
    ``compress`` a ``.gz``, ``.xz`` or ``.bz2`` name is compressed accordingly.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        binary: bool = False,
        encoding: str = "utf-8",
        newline: str | None = None,
        compress: bool = False,
    ) -> None:
        self.path = path
        self._tmp: Path | None = None
        self._target: Path | None = None
        self._raw: IO[bytes] | None = None
        self._done = False
        self._mode: int | None = None
        if is_stdio(path):
            sys.stdout.flush()
            self._stdout = True
            self.file: IO[Any] = sys.stdout.buffer if binary else sys.stdout
            return
        self._stdout = False
        real = Path(os.path.realpath(path))
        if real.exists() and not real.is_file():  # /dev/null, a pipe: no file to keep
            self._raw = open(real, "wb")  # noqa: SIM115
        else:
            self._target = real
            try:
                self._mode = stat.S_IMODE(real.stat().st_mode)
            except OSError:
                self._mode = None
            self._raw = self._create_temp(real)
        stream: IO[bytes] = self._raw
        kind = COMPRESSED.get(real.suffix.lower()) if compress else None
        # the compressors are closed by commit() and abort(), not by a with block
        if kind == "gzip":
            stream = cast(IO[bytes], gzip.GzipFile(filename="", mode="wb", fileobj=stream, mtime=0))
        elif kind == "xz":
            stream = cast(IO[bytes], lzma.LZMAFile(stream, "wb"))  # noqa: SIM115
        elif kind == "bzip2":
            stream = cast(IO[bytes], bz2.BZ2File(stream, "wb"))
        self._stream = stream
        if binary:
            self.file = stream
        else:
            self.file = io.TextIOWrapper(stream, encoding=encoding, newline=newline)

    def _create_temp(self, real: Path) -> IO[bytes]:
        while True:
            tmp = real.with_name(f".{real.name}.{secrets.token_hex(4)}.tmp")
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                continue
            self._tmp = tmp
            return os.fdopen(fd, "wb")

    def write(self, data: Any) -> int:
        return int(self.file.write(data))

    def _close_layers(self) -> None:
        if self._stdout:
            self.file.flush()
            return
        assert self._raw is not None
        try:
            if self.file is not self._raw:
                self.file.close()  # a text wrapper closes the compressor under it
            if self._stream is not self._raw and not self._stream.closed:
                self._stream.close()  # the compressor leaves the file it wrote open
            if not self._raw.closed:
                self._raw.flush()
                if self._tmp is not None:
                    os.fsync(self._raw.fileno())
        finally:
            self._raw.close()

    def commit(self) -> None:
        """Finish the file and put it in place (once; after :meth:`abort`, nothing)."""
        if self._done:
            return
        self._done = True
        try:
            self._close_layers()
            if self._tmp is not None and self._target is not None:
                if self._mode is not None:
                    os.chmod(self._tmp, self._mode)  # a replaced file keeps its mode
                os.replace(self._tmp, self._target)
                self._tmp = None
        finally:
            self._remove_temp()

    def abort(self) -> None:
        """Drop what was written; the target stays as it was."""
        if self._done:
            return
        self._done = True
        try:
            if not self._stdout:
                assert self._raw is not None
                for layer in (self.file, self._stream, self._raw):
                    with contextlib.suppress(OSError, ValueError):
                        layer.close()  # the outer ones first: none flushes into a closed one
        finally:
            self._remove_temp()

    def _remove_temp(self) -> None:
        if self._tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)
            self._tmp = None

    def __enter__(self) -> IO[Any]:
        return self.file

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
