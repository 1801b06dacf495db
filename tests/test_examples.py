"""dbc/examples/: another vehicle from examples (docs/vehicles.md). The hatchback's DBC,
its complete configuration and a few seconds of its bus, which ``apest inspect`` and
``apest replay`` accept as they are, from the command line; and the sample log is what
scripts/hatchback_sample.py makes of the simulator, byte for byte."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "dbc" / "examples"
LOG, TOML = EXAMPLES / "hatchback.log", EXAMPLES / "hatchback.toml"


def apest(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "apest", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_inspect_finds_every_configured_input() -> None:
    proc = apest("inspect", str(LOG.relative_to(REPO)), "--config", str(TOML.relative_to(REPO)))
    assert proc.returncode == 0, proc.stderr
    assert "all 11 configured inputs found" in proc.stdout
    assert "Traceback" not in proc.stderr


def test_replay_reads_every_wheel(tmp_path: Path) -> None:
    import json

    report = tmp_path / "r.json"
    proc = apest("replay", str(LOG), "--config", str(TOML), "--json", str(report), "-q")
    assert proc.returncode == 0, proc.stderr
    # nothing to say about what it read: no rate or gap warning, no bad line, nothing missing
    said = [x for x in proc.stderr.splitlines() if x.startswith("apest replay:")]
    assert said == [] and "Traceback" not in proc.stderr
    r = json.loads(report.read_text())
    assert r["bad_lines"] == 0 and r["never_seen_messages"] == []
    assert {k: v["frames"] > 0 for k, v in r["inputs"].items()} == dict.fromkeys(r["inputs"], True)


def test_the_sample_is_what_the_script_makes(tmp_path: Path) -> None:
    out = tmp_path / "hatchback.log"
    subprocess.run(
        [sys.executable, str(REPO / "scripts" / "hatchback_sample.py"), str(out)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert out.read_bytes() == LOG.read_bytes()
    assert LOG.stat().st_size < 100_000  # small enough to commit
