"""apest as a user installs it: the built wheel in a fresh venv, run outside the checkout.

The wheel is built from this checkout (``uv build``), installed with its runtime
dependencies only (the versions of uv.lock, no extras) into a new virtual
environment, and every command is run from a directory that is not the checkout,
so the DBCs, presets and scenarios must come from the package's own data. The
installed package has no matplotlib, so ``apest demo`` also shows how a missing
optional package is reported: one line naming the extra, exit 2, before any work.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _uv() -> str:
    """The uv that `make` installed (APEST_UV), else one on PATH."""
    for cand in (os.environ.get("APEST_UV"), str(REPO / ".tools" / "bin" / "uv")):
        if cand and Path(cand).is_file():
            return cand
    found = shutil.which("uv")
    if found is None:
        pytest.fail("uv not found: run the tests through `make test` (it installs .tools/bin/uv)")
    return found


def _exits(
    cmd: list[str], cwd: Path, code: int, timeout: float = 300, **kw: object
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd`` (text output captured) and check it exits ``code``."""
    proc = subprocess.run(
        cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False, **kw
    )  # type: ignore[call-overload]
    assert proc.returncode == code, f"{cmd} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc  # type: ignore[no-any-return]


def _run(cmd: list[str], cwd: Path, timeout: float = 300, **kw: object) -> str:
    """Run ``cmd``, check it succeeds, and return its stdout."""
    return _exits(cmd, cwd, 0, timeout, **kw).stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The bin folder of a fresh venv with the wheel and its locked runtime dependencies."""
    uv = _uv()
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    env = dict(os.environ, UV_PYTHON_DOWNLOADS="never")
    _run([uv, "build", "--wheel", "-q", "--out-dir", str(dist), str(REPO)], root, env=env)
    (wheel,) = dist.glob("apest-*.whl")
    pins = root / "pins.txt"  # the lock's runtime versions, as constraints
    _run(
        [
            *(uv, "export", "--frozen", "--no-dev", "--no-emit-project", "--no-hashes"),
            *("--project", str(REPO), "-o", str(pins), "-q"),
        ],
        root,
        env=env,
    )
    venv = root / "venv"
    _run([uv, "venv", "-q", "--python", sys.executable, str(venv)], root, env=env)
    _run(
        [
            uv,
            "pip",
            "install",
            "-q",
            "--python",
            str(venv / "bin" / "python"),
            "-c",
            str(pins),
            str(wheel),
        ],
        root,
        env=env,
    )
    yield venv / "bin"


@pytest.fixture
def outside(tmp_path: Path) -> Path:
    """A working directory with no checkout in sight."""
    work = tmp_path / "elsewhere"
    work.mkdir()
    assert not (work / "dbc").exists()
    return work


def test_the_installed_package_is_not_the_checkout(installed: Path, outside: Path) -> None:
    out = _run([str(installed / "python"), "-c", "import apest; print(apest.__file__)"], outside)
    assert not Path(out.strip()).resolve().is_relative_to(REPO)


def test_help_lists_every_command(installed: Path, outside: Path) -> None:
    out = _run([str(installed / "apest"), "--help"], outside)
    for command in ("replay", "run", "simulate", "demo", "fleet", "report"):
        assert command in out


def test_simulate_then_replay_with_the_packaged_dbc_and_preset(
    installed: Path, outside: Path
) -> None:
    apest = str(installed / "apest")
    _run(
        [
            *(apest, "simulate", "--scenario", "all_wheels_flat", "--seed", "3"),
            *("--duration", "60", "--out", "drive.log", "--truth", "truth.json"),
        ],
        outside,
    )
    _run([apest, "replay", "drive.log", "--json", "report.json", "-q"], outside)
    report = json.loads((outside / "report.json").read_text())
    assert report["frames"] > 20_000
    assert set(report["wheels"]) == {"FL", "FR", "RL", "RR"}
    assert sum(len(w["observations"]) for w in report["wheels"].values()) > 0
    # the J1939 preset (and its DBC) ship as package data too: it looks for J1939's
    # wheel speeds (HRW) in this log, does not find them, and says so
    (outside / "j1939.toml").write_text('preset = "j1939"\n')
    err = _exits([apest, "replay", "drive.log", "--config", "j1939.toml"], outside, 2).stderr
    assert "HRW.FrontAxleLeftWheelSpeed" in err and "no frames" in err


def test_run_on_the_virtual_interface_until_sigterm(installed: Path, outside: Path) -> None:
    name = f"apest-wheel-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(60)
    proc = subprocess.Popen(
        [
            *(str(installed / "apest"), "run", "--interface", "virtual", "--channel", name),
            *("--state-dir", str(outside / "state")),
        ],
        cwd=outside,
        env=dict(os.environ, NOTIFY_SOCKET="@" + name),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        while b"READY=1" not in sock.recv(4096).split(b"\n"):
            pass
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
    assert proc.returncode == 0, err
    assert (outside / "state" / "state.json").is_file()


def test_demo_without_matplotlib_says_so_before_the_drive(installed: Path, outside: Path) -> None:
    proc = _exits([str(installed / "apest"), "demo", "--out", "demo", "--minutes", "1"], outside, 2)
    assert proc.stderr.strip().splitlines() == [
        "apest demo: matplotlib is not installed: pip install 'apest[plot]'"
    ]
    assert proc.stdout == ""  # no drive simulated, nothing replayed
    assert not (outside / "demo").exists()
