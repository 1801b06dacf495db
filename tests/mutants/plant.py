"""Planted bugs: each one must fail a test (``make mutants``; docs/testing.md).

Each ``[[bug]]`` of ``tests/mutants/bugs.toml`` is a small, named mistake: in
``file``, the text ``old`` (which must occur exactly once) becomes ``new``.
The checkout is copied once to a scratch folder; for each bug in turn the copy's
file is patched, the bug's ``tests`` (pytest arguments, relative to the
checkout) run against it, and the file is put back. The bug is *killed* when
pytest reports a failing test; a bug that every test passes *survives*, and a
bug whose ``old`` text is gone (or no longer unique) is an *error*, so the list
cannot rot silently. Last, a control run: the tests that killed the bugs must
pass on the unpatched copy (else the kill was not the bug's). Any survivor,
error or failed control fails the run.

The tests run with ``PYTHONPATH`` set to the scratch copy, so every subprocess
they start (``python -m apest``, the installed ``apest`` script) imports the
mutated code, not the editable install; the run checks that first. Properties
run without shrinking (``APEST_NO_SHRINK``): a failure is all that is needed.

    .venv/bin/python tests/mutants/plant.py            # every bug
    .venv/bin/python tests/mutants/plant.py NAME ...   # only these
    .venv/bin/python tests/mutants/plant.py --check    # only that every patch applies
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BUGS = Path(__file__).with_name("bugs.toml")
#: not copied into the scratch copy: environments, caches, outputs
#: not copied: caches, environments and build outputs. ``.vmcache`` above all: the VM
#: tests' arm64 Debian root holds sparse files, and copied whole it filled the disk
SKIP = {".git", ".venv", ".tools", "out", "mutants", ".mutmut-cache", "__pycache__",
        ".mypy_cache", ".ruff_cache", ".pytest_cache", ".hypothesis", ".vmcache", "build",
        "dist"}  # fmt: skip
#: seconds one bug's tests may take (a bug that makes a loop endless is killed by it)
TIMEOUT_S = 900


@dataclass(frozen=True)
class Bug:
    name: str
    file: str
    old: str
    new: str
    tests: list[str]
    why: str


def load(path: Path = BUGS) -> list[Bug]:
    """The bugs of ``path``; ValueError naming the entry if one is malformed."""
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    bugs, seen = [], set()
    for i, entry in enumerate(doc.get("bug", []), start=1):
        where = f"{path.name}: bug {i} ({entry.get('name', '?')})"
        missing = [k for k in ("name", "file", "old", "new", "tests", "why") if k not in entry]
        if missing:
            raise ValueError(f"{where}: missing {', '.join(missing)}")
        if entry["name"] in seen or not re.fullmatch(r"[a-z0-9_]+", entry["name"]):
            raise ValueError(f"{where}: the name must be unique, in snake_case")
        if entry["old"] == entry["new"] or not entry["tests"]:
            raise ValueError(f"{where}: old equals new, or no tests")
        seen.add(entry["name"])
        bugs.append(Bug(**{k: entry[k] for k in Bug.__dataclass_fields__}))
    if not bugs:
        raise ValueError(f"{path}: no [[bug]] entries")
    return bugs


def problem(bug: Bug, root: Path = ROOT) -> str | None:
    """Why the bug's patch does not apply to the checkout at ``root`` (None if it does)."""
    path = root / bug.file
    if not path.is_file():
        return f"{bug.file} does not exist"
    n = path.read_text(encoding="utf-8").count(bug.old)
    if n != 1:
        return f"its old text occurs {n} times in {bug.file} (expected once)"
    return None


def _scratch() -> Path:
    dst = Path(tempfile.mkdtemp(prefix="apest-mutants-"))
    shutil.copytree(
        ROOT, dst, symlinks=True, dirs_exist_ok=True, ignore=lambda d, names: SKIP & set(names)
    )
    return dst


def _env(scratch: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(scratch), APEST_NO_SHRINK="1", APEST_SKIP_VM="1")
    env.pop("APEST_REQUIRE_VM", None)  # the VM tests are not among a bug's tests
    return env


def _check_imports(scratch: Path) -> None:
    """The scratch copy's apest is the one a subprocess imports, from anywhere."""
    out = subprocess.run(
        [sys.executable, "-c", "import apest; print(apest.__file__)"],
        cwd=tempfile.gettempdir(),
        env=_env(scratch),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).resolve().is_relative_to(scratch.resolve()):
        raise SystemExit(f"mutants: a subprocess imports {out}, not the scratch copy {scratch}")


def _pytest(scratch: Path, args: list[str]) -> tuple[int, str]:
    """Run pytest in the scratch copy: (exit code, output); -1 for a timeout."""
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:randomly",
             "-p", "no:cacheprovider", *args],
            cwd=scratch, env=_env(scratch), capture_output=True, text=True, timeout=TIMEOUT_S,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return -1, f"timed out after {TIMEOUT_S} s"
    return proc.returncode, proc.stdout + proc.stderr


def _failed(out: str) -> list[str]:
    """The ids of the failed tests in pytest's -rf summary."""
    return re.findall(r"^FAILED (\S+)", out, re.MULTILINE)


def run_one(bug: Bug, scratch: Path) -> tuple[str, str, float]:
    """Plant the bug, run its tests, put the file back: (verdict, detail, seconds); the
    detail of a kill is the id of the test that failed."""
    path = scratch / bug.file
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace(bug.old, bug.new, 1), encoding="utf-8")
    t0 = time.perf_counter()
    try:
        rc, out = _pytest(scratch, ["-x", *bug.tests])
    finally:
        path.write_text(text, encoding="utf-8")
    seconds = time.perf_counter() - t0
    if rc == 1 and _failed(out):
        return "killed", _failed(out)[0], seconds
    if rc == 0:
        return "SURVIVED", "every test passed", seconds
    if rc == -1:
        return "ERROR", out, seconds  # a hang is no failing test: name a test that fails
    tail = " | ".join(out.strip().splitlines()[-3:])
    return "ERROR", f"pytest exit {rc}, no failed test: {tail}", seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="run only these bugs")
    ap.add_argument("--check", action="store_true", help="only check that every patch applies")
    args = ap.parse_args(argv)
    try:
        bugs = load()
    except ValueError as exc:
        print(f"mutants: {exc}", file=sys.stderr)
        return 2
    unknown = sorted(set(args.names) - {b.name for b in bugs})
    if unknown:
        print(f"mutants: no such bug: {', '.join(unknown)}", file=sys.stderr)
        return 2
    chosen = [b for b in bugs if not args.names or b.name in args.names]
    bad = [(b, p) for b in chosen if (p := problem(b)) is not None]
    for b, p in bad:
        print(f"mutants: ERROR {b.name}: the patch no longer applies: {p}", file=sys.stderr)
    if bad or args.check:
        return 1 if bad else 0
    scratch = _scratch()
    try:
        _check_imports(scratch)
        t0, failures, killers = time.perf_counter(), 0, {}
        for b in chosen:
            verdict, detail, s = run_one(b, scratch)
            failures += verdict != "killed"
            if verdict == "killed":
                killers[b.name] = detail
            print(f"{verdict:8} {b.name:40} {s:6.1f} s  {detail}", flush=True)
        if killers:  # the killing tests (all their parameters) pass without the bugs
            funcs = {name: test.split("[")[0] for name, test in killers.items()}
            rc, out = _pytest(scratch, sorted(set(funcs.values())))
            failed = {f.split("[")[0] for f in _failed(out)}
            for name, func in funcs.items():
                if rc != 0 and (func in failed or not failed):
                    failures += 1
                    tail = "" if failed else ": " + " | ".join(out.strip().splitlines()[-3:])
                    print(f"ERROR    {name}: {func} fails without the bug too{tail}")
        total = time.perf_counter() - t0
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    killed = len(chosen) - failures
    print(f"mutants: {killed} of {len(chosen)} planted bugs killed, in {total:.0f} s")
    print(f"mutants: {killed} passed, {failures} failed")  # the closing line CI reads
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
