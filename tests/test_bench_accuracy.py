"""bench/accuracy.py regenerates only its own section of its output and shows progress;
its figures are not asserted (they are the benchmark's, not a test's)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "accuracy.py"
QUICK = ["--scenarios", "single_wheel", "--seeds", "2", "--duration", "40", "--jobs", "1",
         "--component-seeds", "0", "--no-foreign"]  # fmt: skip


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=600
    )


def test_a_run_replaces_its_section_and_keeps_everything_else(tmp_path: Path) -> None:
    out = tmp_path / "accuracy.md"
    begin = "<!-- begin bench/accuracy.py main: generated, edit outside these markers -->"
    end = "<!-- end bench/accuracy.py main -->"
    hold = "<!-- begin bench/accuracy.py holdout: generated, edit outside these markers -->"
    hold_end = "<!-- end bench/accuracy.py holdout -->"
    out.write_text(
        f"# Mine\n\nA provenance note.\n\n{begin}\nstale figures\n{end}\n\n"
        f"## Trucks no test has seen\n\nhand-written\n\n{hold}\nholdout figures\n{hold_end}\n"
        "\nA closing note.\n"
    )
    run = _run(*QUICK, "--out", str(out))
    assert run.returncode == 0, run.stderr
    # one line per finished run while it works (stderr is no terminal here)
    assert "[1/2] single_wheel seed" in run.stderr and "[2/2] single_wheel seed" in run.stderr
    text = out.read_text()
    assert text.startswith("# Mine\n\nA provenance note.\n\n" + begin + "\n")
    assert "stale figures" not in text
    assert "### single_wheel" in text and "## Targets (issue 25, default profile)" in text
    after = text.split(end, 1)[1]
    assert after == (
        f"\n\n## Trucks no test has seen\n\nhand-written\n\n{hold}\nholdout figures\n{hold_end}\n"
        "\nA closing note.\n"
    )
    assert not list(tmp_path.glob(".accuracy.md.*"))  # the temporary file is gone


def test_a_file_without_the_section_gets_it_at_its_end(tmp_path: Path) -> None:
    out = tmp_path / "notes.md"
    out.write_text("# Notes\n\nkept\n")
    run = _run(*QUICK, "--out", str(out), "--section", "quick")
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert text.startswith("# Notes\n\nkept\n\n<!-- begin bench/accuracy.py quick: ")
    assert text.rstrip().endswith("<!-- end bench/accuracy.py quick -->")


def test_bad_outputs_are_refused_before_any_run(tmp_path: Path) -> None:
    broken = tmp_path / "broken.md"
    broken.write_text("<!-- end bench/accuracy.py main -->\nno begin\n")
    for args, why in (
        (["--out", str(tmp_path / "no" / "such.md")], "does not exist"),
        (["--out", str(broken)], "missing, doubled or out of order"),
        (["--out", str(tmp_path), "--section", "main"], "not a file"),
        (["--out", str(tmp_path / "x.md"), "--section", "a b"], "letters, digits"),
    ):
        run = _run(*QUICK, *args)
        assert run.returncode == 2, run.stderr
        assert why in run.stderr and "[1/" not in run.stderr  # before the first run
        assert len(run.stderr.strip().splitlines()) == 1
    assert broken.read_text() == "<!-- end bench/accuracy.py main -->\nno begin\n"


def test_a_partial_run_without_out_writes_no_file() -> None:
    docs = BENCH.parents[1] / "docs" / "accuracy.md"
    before = docs.read_bytes()
    run = _run(*QUICK)
    assert run.returncode == 0, run.stderr
    assert "### single_wheel" in run.stdout
    assert "tables are on stdout only" in run.stderr
    assert docs.read_bytes() == before
