"""Finding a fleet's logs and the vehicle each belongs to.

The vehicle of a log is its parent directory's name (a symbolic link's own, not
its target's), or what a mapping CSV (``path,vehicle``; a path may be a
directory) says. A vehicle's logs are replayed in time order of their first
frame (:func:`first_time`).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable
from pathlib import Path

#: file names a directory scan takes as logs (compressed ones too)
LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".db", ".sqlite", ".txt")
_COMPRESSED = (".gz", ".bz2", ".xz")


def _is_log_name(p: Path) -> bool:
    name = p.name.lower()
    for c in _COMPRESSED:
        name = name.removesuffix(c)
    return name.endswith(LOG_SUFFIXES)


def discover(
    inputs: Iterable[str | Path], exclude: Iterable[str | Path] = ()
) -> tuple[list[Path], list[tuple[str, str]]]:
    """The log files named or found (recursively) in directories; and inputs that are
    neither, or another link to a file already found. A directory's files in
    ``exclude`` (the table being written: ``.csv`` is a log format too) are not logs."""
    found: list[Path] = []
    problems: list[tuple[str, str]] = []
    skip = {Path(e).resolve() for e in exclude}
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            logs = (q for q in p.rglob("*") if q.is_file() and _is_log_name(q))
            found.extend(sorted(q for q in logs if not skip or q.resolve() not in skip))
        elif p.exists():
            found.append(p)
        else:
            problems.append((str(p), "no such file or directory"))
    seen: dict[Path, str] = {}  # resolved -> the path it was first found as
    unique = []
    for p in found:
        r, here = p.resolve(), os.path.abspath(p)
        if r not in seen:
            seen[r] = here
            unique.append(p)
        elif seen[r] != here:  # another link to a file already taken (else: named twice)
            problems.append((str(p), f"the same file as {seen[r]}, replayed once"))
    return unique, problems


def load_mapping(path: str | Path) -> dict[Path, str]:
    """``path,vehicle`` rows (an optional header line); paths relative to the mapping file."""
    path = Path(path)
    out: dict[Path, str] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for n, row in enumerate(csv.reader(fh), 1):
            if not row or row[0].startswith("#"):
                continue
            if len(row) < 2 or not row[0].strip() or not row[1].strip():
                raise ValueError(f"{path}:{n}: expected 'path,vehicle'")
            if n == 1 and [c.strip().lower() for c in row[:2]] == ["path", "vehicle"]:
                continue
            p = Path(row[0].strip())
            out[(p if p.is_absolute() else path.parent / p).resolve()] = row[1].strip()
    return out


def vehicle_of(path: Path, mapping: dict[Path, str] | None = None) -> str:
    """The mapping's vehicle for the file or its nearest mapped directory, else the
    name of the directory it is in.

    A symbolic link counts where it is, not where it points: a directory of links
    per vehicle into one archive names each vehicle by its own directory. The
    mapping is looked up along the link's directories first, then along the
    target's.
    """
    here = Path(os.path.abspath(path))  # lexically: ``..`` folded, links kept
    if mapping:
        for q in (here, *here.parents):
            if (v := mapping.get(q.resolve())) is not None:
                return v
        for q in path.resolve().parents:
            if q in mapping:
                return mapping[q]
    return here.parent.name or "-"


def group_by_vehicle(
    paths: Iterable[Path], mapping: dict[Path, str] | None = None
) -> dict[str, list[str]]:
    """Absolute log paths per vehicle, vehicles sorted by name."""
    groups: dict[str, list[str]] = {}
    for p in paths:
        groups.setdefault(vehicle_of(p, mapping), []).append(str(p.resolve()))
    return dict(sorted(groups.items()))


def first_time(path: str | Path, max_items: int = 10000) -> float:
    """The time of the log's first frame (inf if none in the first ``max_items`` items)."""
    from apest.io.frames import Frame
    from apest.io.logformats import iter_log

    try:
        for n, item in enumerate(iter_log(Path(path))):
            if type(item) is Frame:
                return item.t
            if n >= max_items:
                break
    except Exception:  # a bad file: the replay reports it
        pass
    return math.inf
