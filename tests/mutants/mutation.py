"""Mutation testing of apest/core with mutmut, one module at a time (``make mutation``).

mutmut changes the module's code in many small ways (an operator, a constant, a
comparison, a dropped call: each change a *mutant*) and runs the tests that cover
it against each; a mutant the tests pass *survived*. The score is the killed
share. Runs are long and CPU-heavy, so they stay out of CI: one module at a time,
against only the tests of :data:`TESTS` (the ones that exercise it), one worker.

Each module runs in its own copy of the checkout, ``out/mutation/<module>/`` (kept,
so ``mutmut results`` and ``mutmut show NAME`` work there afterwards), with the
``[tool.mutmut]`` settings written into the copy's pyproject.toml; the summary goes
to ``out/mutation/<module>.json`` and one line per module is printed:

    .venv/bin/python tests/mutants/mutation.py weco reference   # these modules
    .venv/bin/python tests/mutants/mutation.py                  # every core module
    .venv/bin/python tests/mutants/mutation.py --table          # the scores so far

docs/testing.md records the scores and explains each surviving mutant that is
equivalent (changes nothing a caller can observe).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "mutation"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from plant import SKIP as COPY_SKIP  # noqa: E402  (what a scratch copy leaves out)

#: per core module, the tests that exercise it (mutmut runs only those that reach the
#: mutated function, out of these). Ordered: the filter and the event fit, the modules
#: that change most often, come last. event.py and params.py hold
#: dataclasses only: mutmut mutates functions, and finds nothing to change there.
TESTS: dict[str, list[str]] = {
    "weco": ["tests/test_weco.py", "tests/test_bulk_components.py"],
    "reference": ["tests/test_reference.py", "tests/test_bulk_components.py"],
    "derivative": ["tests/test_derivative.py", "tests/test_bulk_components.py"],
    "delay": ["tests/test_delay.py", "tests/test_bulk_components.py"],
    "signals": ["tests/test_signals.py", "tests/test_estimator.py"],
    "inputs": ["tests/test_inputs.py", "tests/test_codec.py"],
    "history": ["tests/test_history.py", "tests/test_estimator.py", "tests/test_fit_error.py"],
    "cusum": ["tests/test_cusum.py"],
    "lag": ["tests/test_lag.py"],
    "observer": ["tests/test_observer_contract.py", "tests/test_observer.py"],
    "dequantize": ["tests/test_dequantize.py"],
    "resample": ["tests/test_resample.py"],
    # tick_many's property (40 drives, 10 s) on a few fixed drives instead, and the fit's
    # faults without the replays and the daemon of test_fit_error.py: a second or two
    "wheel": [
        "tests/test_wheel.py",
        "tests/test_wheel_parts.py",
        "tests/test_estimator.py",
        "tests/test_tick_many_parts.py",
        "tests/test_estimator_parts.py",
    ],
    "estimator": [
        "tests/test_estimator.py",
        "tests/test_tick_many_parts.py",
        "tests/test_estimator_parts.py",
    ],
    "recursive_filter": ["tests/test_recursive_filter.py"],
    "change_filter": ["tests/test_change_filter.py"],
    "onset_scores": ["tests/test_onset_scores.py", "tests/test_onset_fit.py"],
    "onset_design": ["tests/test_onset_design.py", "tests/test_onset_fit.py", "tests/test_lag.py"],
    "onset_fit": [
        "tests/test_onset_fit_parts.py",
        "tests/test_onset_fit_search.py",
        "tests/test_onset_fit_window.py",
        "tests/test_onset_fit.py",
        "tests/test_fit_error.py",
        "tests/test_lag.py",
    ],
}


def _toml_list(xs: list[str]) -> str:
    return "[" + ", ".join(json.dumps(x) for x in xs) + "]"


def _prepare(module: str) -> Path:
    """A fresh copy of the checkout for this module, its pyproject set up for mutmut."""
    work = OUT / module
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(ROOT, work, symlinks=True, ignore=lambda d, names: COPY_SKIP & set(names))
    pyproject = work / "pyproject.toml"
    tests = TESTS[module]
    pyproject.write_text(
        pyproject.read_text(encoding="utf-8")
        + "\n[tool.mutmut]\n"
        + 'source_paths = ["apest"]\n'
        + f'only_mutate = ["apest/core/{module}.py"]\n'
        + f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
        + 'pytest_add_cli_args = ["-p", "no:randomly", "-p", "no:cacheprovider"]\n'
        # the tests read the DBCs, docs and units of the checkout too
        + 'also_copy = ["dbc", "docs", "systemd", "bench", "README.md", "DEVELOPERS.md"]\n'
        + "use_git_change_detection = false\n"
        + "use_setproctitle = false\n",
        encoding="utf-8",
    )
    return work


def _statuses(work: Path, module: str) -> dict[str, int | None]:
    """Each mutant's exit code from mutmut's record (1 killed, 0 survived, ...)."""
    meta = work / "mutants" / "apest" / "core" / f"{module}.py.meta"
    doc = json.loads(meta.read_text(encoding="utf-8"))
    codes: dict[str, int | None] = doc["exit_code_by_key"]
    return codes


def run(module: str) -> dict[str, object]:
    """Run mutmut on one core module; return (and save) its summary."""
    work = _prepare(module)
    env = dict(os.environ, APEST_NO_SHRINK="1", APEST_SKIP_VM="1")
    env.pop("APEST_REQUIRE_VM", None)
    env.pop("PYTHONPATH", None)
    t0 = time.perf_counter()
    mutmut = Path(sys.executable).with_name("mutmut")
    log = OUT / f"{module}.log"
    with open(log, "w", encoding="utf-8") as fh:
        subprocess.run(
            [str(mutmut), "run", "--max-children", "1"],
            cwd=work, env=env, stdout=fh, stderr=subprocess.STDOUT, check=False,
        )  # fmt: skip
    return summarize(module, time.perf_counter() - t0)


def summarize(module: str, seconds: float) -> dict[str, object]:
    """The summary of ``module``'s run from mutmut's record (also of a run that was
    stopped: the mutants it did not reach are ``not_run``, and the score is of the
    others); saved as ``out/mutation/<module>.json``."""
    work = OUT / module
    codes = _statuses(work, module)
    killed = sorted(k for k, c in codes.items() if c in (1, 3))
    survived = sorted(k for k, c in codes.items() if c == 0)
    timeout = sorted(k for k, c in codes.items() if c in (24, 36, 152, 255, -24))
    # 33 is mutmut's "no tests": none of TESTS reached the mutated function, so the
    # mutant was never run; it counts as not killed, and TESTS should be mended
    no_tests = sorted(k for k, c in codes.items() if c == 33)
    not_run = sorted(k for k, c in codes.items() if c is None)
    other = sorted(k for k in codes if k not in {*killed, *survived, *timeout, *no_tests, *not_run})
    # a timeout is a mutant that made the tests hang or crawl: the tests noticed it
    ran = len(codes) - len(not_run)
    score = (len(killed) + len(timeout)) / ran if ran else 0.0
    summary: dict[str, object] = {
        "module": f"apest/core/{module}.py",
        "mutants": len(codes),
        "killed": len(killed),
        "timeout": len(timeout),
        "survived": survived,
        "no_tests": no_tests,
        "not_run": len(not_run),
        "other": {k: codes[k] for k in other},
        "score_pct": round(100 * score, 1),
        "seconds": round(seconds),
        "tests": TESTS[module],
    }
    (OUT / f"{module}.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary


def recheck(module: str, only: list[str] | None = None) -> dict[str, object]:
    """Run the survivors of the last run of ``module`` (and the mutants no test reached)
    again, against the tests as they are now: after tests were added, far quicker than
    a new run. Each is run as mutmut runs it (``MUTANT_UNDER_TEST`` selects it in the
    run's copy of the code), against all of the module's :data:`TESTS`; with ``only``,
    only the mutants whose names contain one of its strings (the others stay as they
    were)."""
    work = OUT / module
    path = OUT / f"{module}.json"
    summary: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    mutants = work / "mutants"
    # the tests as they are now, into the run's copy, with the modules they import
    # (conftest, another test file's helpers)
    helpers = [str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("*.py")]
    for test in {*TESTS[module], *helpers}:
        shutil.copy2(ROOT / test, mutants / test)
    shutil.copy2(ROOT / "tests" / "mutants" / "mutation.py", mutants / "tests" / "mutants")
    env = dict(os.environ, APEST_NO_SHRINK="1", APEST_SKIP_VM="1", PYTHONPATH=str(mutants))
    env.pop("APEST_REQUIRE_VM", None)

    def pytest(name: str, limit: float | None) -> int:
        return subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:randomly",
             "-p", "no:cacheprovider", *TESTS[module]],
            cwd=mutants, env=dict(env, MUTANT_UNDER_TEST=name),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False, timeout=limit,
        ).returncode  # fmt: skip

    t0 = time.perf_counter()
    if pytest("", None) != 0:
        raise RuntimeError(f"mutation: {module}: the tests fail on the unmutated copy")
    # a mutant that makes the tests loop or crawl: several times the clean run is a kill
    limit = 5 * (time.perf_counter() - t0) + 30.0
    again = [*summary["survived"], *summary.get("no_tests", [])]
    survived = [name for name in again if only and not any(o in name for o in only)]
    timeout: list[str] = []
    for name in (name for name in again if name not in survived):
        try:
            rc = pytest(name, limit)
        except subprocess.TimeoutExpired:
            timeout.append(name)
            continue
        if rc == 0:
            survived.append(name)
        elif rc < 0:  # killed by a signal (out of memory, a stray kill): not a verdict
            raise RuntimeError(f"mutation: {name}: pytest was killed by signal {-rc}")
        elif rc not in (1, 3):
            raise RuntimeError(f"mutation: {name}: pytest exited {rc}")
    killed = summary["mutants"] - len(survived) - summary["timeout"] - len(timeout)
    killed -= len(summary["other"]) + summary.get("not_run", 0)
    summary.update(
        killed=killed,
        timeout=summary["timeout"] + len(timeout),
        survived=survived,
        no_tests=[],
        score_pct=round(
            100
            * (killed + summary["timeout"] + len(timeout))
            / (summary["mutants"] - summary.get("not_run", 0)),
            1,
        ),
        recheck_seconds=round(time.perf_counter() - t0),
        tests=TESTS[module],
    )
    path.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary


def table() -> str:
    """The scores of every module run so far, as docs/testing.md's table."""
    rows = [
        "| module | mutants | killed | survived | reached by no test | score | run time |",
        "|---|---|---|---|---|---|---|",
    ]
    for module in TESTS:
        path = OUT / f"{module}.json"
        if not path.exists():
            rows.append(f"| {module} | not run yet | | | | | |")
            continue
        s = json.loads(path.read_text(encoding="utf-8"))
        run = f"{s['mutants']}" + (f" ({s['not_run']} not run)" if s.get("not_run") else "")
        rows.append(
            f"| {module} | {run} | {s['killed'] + s['timeout']} | {len(s['survived'])}"
            f" | {len(s.get('no_tests', []))} | {s['score_pct']:.1f} % | {s['seconds']} s |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help=f"core modules (default: all): {', '.join(TESTS)}")
    ap.add_argument("--table", action="store_true", help="print the scores so far (markdown)")
    ap.add_argument(
        "--recheck", action="store_true", help="run the last run's survivors against the tests now"
    )
    ap.add_argument("--only", action="append", help="with --recheck: mutants named with this")
    ap.add_argument(
        "--summarize", action="store_true", help="the summary of a run that was stopped"
    )
    args = ap.parse_args(argv)
    if args.table:
        print(table())
        return 0
    unknown = [m for m in args.modules if m not in TESTS]
    if unknown:
        print(f"mutation: no such core module: {', '.join(unknown)}", file=sys.stderr)
        return 2
    OUT.mkdir(parents=True, exist_ok=True)
    for module in args.modules or list(TESTS):
        if args.summarize:  # the run's time is what mutmut's log cannot say: keep it
            done = OUT / f"{module}.json"
            seconds = (
                json.loads(done.read_text(encoding="utf-8"))["seconds"] if done.exists() else 0
            )
            s = summarize(module, seconds)
        else:
            s = recheck(module, args.only) if args.recheck else run(module)
        print(
            f"{module:18} {s['score_pct']:5.1f} % of {s['mutants']} mutants killed"
            f" ({s['timeout']} by timeout), {len(s['survived'])} survived,"  # type: ignore[arg-type]
            f" {len(s['no_tests'])} reached by no test,"  # type: ignore[arg-type]
            f" {len(s['other'])} other, in {s['seconds']} s"  # type: ignore[arg-type]
            f"  -> out/mutation/{module}.json",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
