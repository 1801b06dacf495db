"""The learned state on disk: one JSON file, written atomically, checked on load.

The file holds each wheel's :meth:`~apest.core.estimator.Estimator.state_dict`
with a schema version and a fingerprint of what that learning belongs to: the
wheels and their signal mapping, the vehicle inputs, the estimator parameters
and the input DBC's content. A file that does not parse is *corrupt*; one of
another schema or fingerprint is *foreign*. Either is moved aside
(``state.json.corrupt-<UTC time>`` / ``.foreign-<UTC time>``) so a wrong file is
never silently learned on, and never lost.

Writing: a temporary file in the same folder, fsync, rename over the old one,
fsync the folder. A crash at any point leaves the old or the new file whole;
the temporary file a crash leaves behind is removed at the next start
(:meth:`StateFile.remove_temporaries`).

>>> import tempfile
>>> d = Path(tempfile.mkdtemp())
>>> f = StateFile(d)
>>> f.save({"FL": {"estimate": 0.4, "count": 3, "var": 0.01}}, "abc") > 0
True
>>> f.load("abc").wheels
{'FL': {'count': 3.0, 'estimate': 0.4, 'var': 0.01}}
>>> _ = (d / ".state.json.x1.tmp").write_text('{"schema"')  # a save killed midway
>>> f.remove_temporaries(), f.load("abc").outcome
(['.state.json.x1.tmp'], 'restored')
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from apest import __version__
from apest.config import Config
from apest.engine import Engine

SCHEMA = 1
STATE_FILE = "state.json"
#: keys each wheel's saved state must carry, as finite numbers
REQUIRED_KEYS = ("estimate", "count", "var")

WheelStates = dict[str, dict[str, float]]
Outcome = Literal["restored", "absent", "corrupt", "foreign"]


def _sha256_file(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return "unreadable"


def fingerprint_parts(config: Config) -> dict[str, Any]:
    """What learned state is only valid for (the fingerprint's input, for messages)."""
    return {
        "profile": config.profile,
        "wheels": {
            n: [w.speed, w.pressure, w.axle, w.side] for n, w in sorted(config.wheels.items())
        },
        "inputs": {n: r for n, r in sorted(config.inputs.items()) if r},
        "estimator": dataclasses.asdict(config.estimator),
        "match": [config.can.match, config.can.source_address],
        "dbc_sha256": [_sha256_file(p) for p in config.dbc_paths()],  # every DBC merged
    }


def fingerprint(config: Config) -> str:
    """A short, stable hash of :func:`fingerprint_parts`."""
    text = json.dumps(fingerprint_parts(config), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def differing_parts(a: Config, b: Config) -> list[str]:
    """The top-level fingerprint parts that differ between two configurations."""
    pa, pb = fingerprint_parts(a), fingerprint_parts(b)
    return [k for k in pa if json.dumps(pa[k], default=str) != json.dumps(pb[k], default=str)]


def valid_wheels(doc: Any) -> WheelStates | None:
    if not isinstance(doc, dict) or not doc:
        return None
    out: WheelStates = {}
    for name, st in doc.items():
        if not isinstance(name, str) or not isinstance(st, dict):
            return None
        clean: dict[str, float] = {}
        for k, v in st.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                return None
            clean[str(k)] = float(v)
        if any(k not in clean for k in REQUIRED_KEYS) or clean["count"] < 0:
            return None
        out[name] = clean
    return out


@dataclass(frozen=True, slots=True)
class LoadResult:
    """What :meth:`StateFile.load` found."""

    outcome: Outcome
    wheels: WheelStates | None = None
    reason: str = ""
    moved_to: Path | None = None
    saved_at: str | None = None


class StateFile:
    """``<dir>/state.json``: save atomically, load with checks, move bad files aside."""

    def __init__(self, directory: Path, name: str = STATE_FILE) -> None:
        self.dir = directory
        self.path = directory / name
        #: fault injection (tests only, APEST_FAULT_INJECT=save_pause_s=S): pause this
        #: long with half of the temporary file written, so a kill lands mid-save
        self.pause_s = 0.0

    @classmethod
    def open(cls, directory: Path) -> StateFile:
        """The state file in ``directory``, created if missing; ValueError naming the
        directory if apest cannot create it or write there."""
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"state directory {directory}: {exc.strerror or exc}") from None
        if not os.access(directory, os.W_OK | os.X_OK):
            raise ValueError(f"state directory {directory}: not writable")
        return cls(directory)

    def remove_temporaries(self) -> list[str]:
        """Delete the temporary files of saves that never finished; return their names."""
        removed = []
        for tmp in sorted(self.dir.glob(f".{self.path.name}.*.tmp")):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp.name)
        return removed

    def document(self, wheels: WheelStates, fp: str) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "fingerprint": fp,
            "apest_version": __version__,
            "saved_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "wheels": wheels,
        }

    def save(self, wheels: WheelStates, fp: str) -> int:
        """Write the state atomically; return its size. Raises OSError."""
        data = (json.dumps(self.document(wheels, fp), indent=1, sort_keys=True) + "\n").encode()
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=f".{self.path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                if self.pause_s > 0:
                    half = len(data) // 2
                    fh.write(data[:half])
                    fh.flush()
                    time.sleep(self.pause_s)
                    data_rest = data[half:]
                else:
                    data_rest = data
                fh.write(data_rest)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        dfd = os.open(self.dir, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
        return len(data)

    def load(self, fp: str) -> LoadResult:
        """Read the state for fingerprint ``fp``; move a corrupt or foreign file aside."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return LoadResult("absent")
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            return self._aside("corrupt", f"not JSON: {exc}")
        if not isinstance(doc, dict):
            return self._aside("corrupt", "not a JSON object")
        if doc.get("schema") != SCHEMA:
            return self._aside("foreign", f"schema {doc.get('schema')!r}, expected {SCHEMA}")
        if doc.get("fingerprint") != fp:
            return self._aside(
                "foreign", f"fingerprint {doc.get('fingerprint')!r} is not this config's {fp!r}"
            )
        wheels = valid_wheels(doc.get("wheels"))
        if wheels is None:
            return self._aside("corrupt", "wheels missing or malformed")
        saved_at = doc.get("saved_at")
        return LoadResult(
            "restored", wheels, saved_at=saved_at if isinstance(saved_at, str) else None
        )

    def set_aside(self, kind: Literal["corrupt", "foreign"], reason: str) -> LoadResult:
        """Move the file aside (e.g. when restoring it failed after loading)."""
        return self._aside(kind, reason)

    def _aside(self, kind: Literal["corrupt", "foreign"], reason: str) -> LoadResult:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        target = self.path.with_name(f"{self.path.name}.{kind}-{stamp}")
        n = 1
        while target.exists():
            n += 1
            target = self.path.with_name(f"{self.path.name}.{kind}-{stamp}.{n}")
        try:
            os.replace(self.path, target)
        except OSError as exc:
            return LoadResult(kind, reason=f"{reason}; could not move it aside: {exc}")
        return LoadResult(kind, reason=reason, moved_to=target)


def resolve_state_dir(cli: str | None, config: Config, env: dict[str, str] | None = None) -> Path:
    """--state-dir, else daemon.state_dir, else $STATE_DIRECTORY (its first), else /var/lib/apest.

    A relative ``daemon.state_dir`` is relative to the config file's folder.
    """
    env = dict(os.environ) if env is None else env
    if cli:
        return Path(cli)
    if config.daemon.state_dir:
        p = Path(config.daemon.state_dir)
        return p if p.is_absolute() else config.base_dir / p
    sd = env.get("STATE_DIRECTORY", "")
    if sd:
        return Path(sd.split(":")[0])
    return Path("/var/lib/apest")


def restore(engine: Engine, state: StateFile, fp: str, log: Any) -> LoadResult:
    """Resume the learned state kept in ``state`` into ``engine``, and say what happened.

    A file that loads but does not restore (a value the estimator refuses) is moved
    aside as corrupt, and the engine keeps the configured values. Logs
    ``state_temp_removed`` (an unfinished save was cleaned up), then one of
    ``state_restored``, ``state_absent`` or ``state_moved_aside``.
    """
    leftovers = state.remove_temporaries()
    if leftovers:
        log.warning(
            "state_temp_removed",
            dir=str(state.dir),
            files=leftovers,
            note="an unfinished save (apest was killed while saving); state.json is whole",
        )
    res = state.load(fp)
    if res.outcome == "restored" and res.wheels is not None:
        before = engine.learned_state()
        try:
            engine.restore(res.wheels)
        except (KeyError, ValueError, TypeError) as exc:
            engine.restore(before)
            res = state.set_aside("corrupt", f"cannot restore it: {exc}")
    path = str(state.path)
    if res.outcome == "restored":
        log.info(
            "state_restored",
            path=path,
            saved_at=res.saved_at,
            wheels={
                w.name: {"estimate_bar": round(w.filter.estimate, 4), "n": w.filter.count}
                for w in engine.wheels
            },
        )
    elif res.outcome == "absent":
        log.info("state_absent", path=path, note="starting from the configured values")
    else:
        log.warning(
            "state_moved_aside",
            path=path,
            kind=res.outcome,
            reason=res.reason,
            moved_to=str(res.moved_to) if res.moved_to else None,
            note="starting from the configured values",
        )
    return res
