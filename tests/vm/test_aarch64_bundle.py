"""The aarch64 bundle on an arm64 Python, under user-mode emulation, against x86_64.

No arm64 machine is needed, nor binfmt_misc: ``qemu-aarch64-static -L ROOT
ROOT/usr/bin/python3.11`` runs Debian 12's arm64 Python 3.11 (ROOT from ``debootstrap
--foreign --arch arm64 --variant=minbase``, its packages unpacked with ``dpkg -x``,
cached in the VM cache folder). That Python cannot start a second arm64 program, so
there is no venv and no pip inside: the aarch64 bundle's wheels are installed into a
folder by the bundle's own pip on the host (``--no-index --require-hashes --platform
manylinux_2_28_aarch64 --python-version 3.11 --only-binary=:all:``), and ``apest
replay`` runs from it (``PYTHONPATH``, no site-packages). The x86_64 bundle is installed
and run the same way by the host's Python 3.11.

Both replay the demo's drive (``apest demo``'s: all_wheels_flat, seed 1, ten minutes).
Their reports and the frames they publish are the same bytes, and so is every braking
event at full precision (``float.hex``) but its estimate. The estimates differ from
the ninth significant digit of the observation's variance on: the event fit's
variance comes from sums of squares that numpy computes with OpenBLAS (matmul, QR,
pinv), whose kernels sum in a different order on each CPU, and the fit's curvature
(a difference of nearly equal sums) magnifies last-bit differences; the same happens
between x86_64 CPUs (OPENBLAS_CORETYPE=Prescott, Haswell, SkylakeX give three
variances) and between arm64 ones (ARMV8, CORTEXA53, NEOVERSEN1). The filter's
estimate moves by a few 1e-11 bar at most (3.3e-11 on the demo drive), far below
the report's 1e-6 and the frames' 0.001 bar, so the report and the bus are the same
on every one of them. The test prints that difference; it asserts nothing about it,
as the two are not meant to be equal bit for bit.

Needs qemu-user-static and debootstrap (tests/vm/install-deps.sh), root or sudo without
a password (for debootstrap) and, the first time, the Debian mirror; skipped like the VM
tests (APEST_SKIP_VM), and failing instead under ``make test`` (APEST_REQUIRE_VM).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import vmharness

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bundling

pytestmark = pytest.mark.vm

SUITE = "bookworm"
MIRROR = "http://deb.debian.org/debian"
PACKAGES = "python3-minimal,libpython3.11-stdlib"
ROOT_NAME = f"arm64-{SUITE}-python3.11"
PYTHON = "3.11"

#: run inside each Python: the CLI's replay, with its result kept for the events
DRIVER = """\
import json, platform, sys, time
import apest.replay.bulk as bulk
from apest.cli import main

kept = {}
replay = bulk.fast_replay_log

def keep(*args, **kwargs):
    kept["result"] = result = replay(*args, **kwargs)
    return result

bulk.fast_replay_log = keep
log, out = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
code = main(["replay", log, "--json", out + "/report.json", "--out-log", out + "/frames.log", "-q"])
seconds = time.perf_counter() - t0
import apest, numpy

def full(x):
    return x.hex() if isinstance(x, float) else x

fields = ("wheel", "t", "t_start", "t_end", "accepted", "reason", "pressure_bar",
          "estimate_bar", "rule")
events = [[full(getattr(e, f)) for f in fields] for e in kept["result"].events]
json.dump({"code": code, "machine": platform.machine(), "apest": apest.__file__,
           "numpy": numpy.__file__, "numpy_version": numpy.__version__,
           "replay_s": seconds, "fields": fields, "events": events},
          open(out + "/run.json", "w"))
"""


@pytest.fixture(scope="module")
def emulation_ready() -> None:
    required = bool(os.environ.get("APEST_REQUIRE_VM"))
    if os.environ.get("APEST_SKIP_VM") and not required:
        pytest.skip("APEST_SKIP_VM is set")
    missing = [t for t in ("qemu-aarch64-static", "debootstrap", "dpkg") if not shutil.which(t)]
    reason = None
    if missing:
        reason = f"{', '.join(missing)} not installed (run tests/vm/install-deps.sh)"
    elif as_root() is None:
        reason = "debootstrap needs root (or sudo without a password)"
    if reason:
        if required:
            pytest.fail(f"aarch64 emulation unavailable under make test: {reason}")
        pytest.skip(f"aarch64 emulation unavailable: {reason}")


def as_root() -> list[str] | None:
    """The prefix that runs a command as root here: none, sudo, or None if neither."""
    if os.geteuid() == 0:
        return []
    if shutil.which("sudo") and subprocess.run(["sudo", "-n", "true"], check=False).returncode == 0:
        return ["sudo", "-n"]
    return None


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@pytest.fixture(scope="module")
def arm64_root(emulation_ready: None) -> Path:
    """Debian's arm64 Python 3.11 in a folder (cached: about 20 s to fetch, 280 MB)."""
    cache = vmharness.cache_dir()
    root = cache / ROOT_NAME
    with locked(cache / f"{ROOT_NAME}.lock"):
        if (root / ".complete").is_file():
            return root
        tmp = cache / f"{ROOT_NAME}.tmp{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        t0 = time.monotonic()
        sudo = as_root() or []
        cmd = [*sudo, "debootstrap", "--foreign", "--arch", "arm64", "--variant=minbase"]
        cmd += [f"--include={PACKAGES}", SUITE, str(tmp), MIRROR]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, check=False)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        debs = sorted((tmp / "var/cache/apt/archives").glob("*.deb"))
        assert any(d.name.startswith("python3.11-minimal_") for d in debs), debs
        for deb in debs:
            subprocess.run([*sudo, "dpkg", "-x", str(deb), str(tmp)], check=True, timeout=300)
        if sudo:  # the cache is the user's, as the rest of it
            owner = f"{os.getuid()}:{os.getgid()}"
            subprocess.run([*sudo, "chown", "-R", owner, str(tmp)], check=True, timeout=300)
        for deb in debs:
            deb.unlink()
        (tmp / ".complete").write_text(" ".join(cmd) + "\n")
        shutil.rmtree(root, ignore_errors=True)
        tmp.rename(root)
        print(f"arm64 root: fetched and unpacked in {time.monotonic() - t0:.1f} s")
    return root


def host_python() -> str:
    """A CPython 3.11 on the host (the x86_64 side): Debian's, else this one."""
    for cand in ("/usr/bin/python3.11", sys.executable):
        probe = subprocess.run(
            [cand, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
            capture_output=True,
            text=True,
            check=False,
        )
        if probe.returncode == 0 and probe.stdout.strip() == PYTHON:
            return cand
    pytest.fail("no CPython 3.11 on the host to compare with")


def install_target(bundle: Path, arch: str, site: Path, tmp: Path) -> None:
    """The bundle's wheels for CPython 3.11 on ``arch`` into ``site``, by its own pip,
    from the bundle alone, checked against its hashes."""
    with tarfile.open(bundle) as tar:
        tar.extractall(tmp, filter="data")
    top = tmp / bundle.name.removesuffix(".tar.gz")
    (pip,) = (top / "wheels").glob("pip-*.whl")
    cmd = [host_python(), str(pip / "pip"), "--isolated", "--disable-pip-version-check"]
    cmd += ["install", "--no-index", "--require-hashes", "--only-binary=:all:"]
    cmd += ["--find-links", str(top / "wheels"), "--target", str(site)]
    cmd += ["--platform", f"manylinux_2_28_{arch}", "--platform", f"manylinux2014_{arch}"]
    cmd += ["--python-version", PYTHON, "--implementation", "cp", "--abi", "cp311"]
    cmd += ["--root-user-action=ignore", "-q", "-r", str(top / "requirements.txt")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def replay(python: list[str], site: Path, log: Path, out: Path) -> tuple[dict[str, Any], float]:
    out.mkdir()
    driver = out.parent / "driver.py"
    driver.write_text(DRIVER)
    t0 = time.monotonic()
    proc = subprocess.run(
        [*python, "-S", str(driver), str(log), str(out)],
        capture_output=True,
        text=True,
        timeout=1200,
        check=False,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(site), "LANG": "C.UTF-8"},
    )
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    run: dict[str, Any] = json.loads((out / "run.json").read_text())
    assert run["code"] == 0
    for module in ("apest", "numpy"):
        assert Path(run[module]).is_relative_to(site), run[module]  # the bundle's, not ours
    return run, wall


def test_the_demo_drive_replays_on_aarch64_as_on_x86_64(arm64_root: Path, tmp_path: Path) -> None:
    started = time.monotonic()
    bundles = bundling.build(tmp_path / "dist")
    log = tmp_path / "demo.log"
    sim = subprocess.run(
        [
            *(sys.executable, "-m", "apest", "simulate", "--scenario", "all_wheels_flat"),
            *("--seed", "1", "--duration", "600", "--out", str(log)),
            *("--truth", str(tmp_path / "truth.json")),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert sim.returncode == 0, sim.stderr
    sites = {arch: tmp_path / f"site-{arch}" for arch in bundles}
    for arch, bundle in bundles.items():
        install_target(bundle, arch, sites[arch], tmp_path / f"unpacked-{arch}")
    arm_python = [
        "qemu-aarch64-static",
        "-L",
        str(arm64_root),
        str(arm64_root / "usr/bin/python3.11"),
    ]
    x86, x86_s = replay([host_python()], sites["x86_64"], log, tmp_path / "x86_64")
    arm, arm_s = replay(arm_python, sites["aarch64"], log, tmp_path / "aarch64")
    assert (x86["machine"], arm["machine"]) == ("x86_64", "aarch64")
    assert x86["numpy_version"] == arm["numpy_version"]
    print(
        f"demo drive replayed: x86_64 {x86_s:.1f} s (replay {x86['replay_s']:.1f} s), "
        f"aarch64 under emulation {arm_s:.1f} s (replay {arm['replay_s']:.1f} s); "
        f"whole test {time.monotonic() - started:.1f} s"
    )

    report_x86 = json.loads((tmp_path / "x86_64/report.json").read_text())
    report_arm = json.loads((tmp_path / "aarch64/report.json").read_text())
    assert sum(len(w["observations"]) for w in report_x86["wheels"].values()) >= 40
    assert report_arm == report_x86
    assert (tmp_path / "aarch64/frames.log").read_bytes() == (
        tmp_path / "x86_64/frames.log"
    ).read_bytes()

    fields = x86["fields"]
    est = fields.index("estimate_bar")
    assert len(arm["events"]) == len(x86["events"])
    worst = 0.0
    for a, b in zip(arm["events"], x86["events"], strict=True):
        # when, which wheel, accepted or why not, and the observed pressure: bit for bit
        assert a[:est] + a[est + 1 :] == b[:est] + b[est + 1 :], (a, b)
        if a[est] is not None:
            worst = max(worst, abs(float.fromhex(a[est]) - float.fromhex(b[est])))
    differ = sum(a[est] != b[est] for a, b in zip(arm["events"], x86["events"], strict=True))
    print(
        f"{len(x86['events'])} events, the same bit for bit but the estimate: it differs in "
        f"{differ}, by at most {worst:.2e} bar (OpenBLAS kernels; see the docstring)"
    )
