"""Build the offline install bundles (scripts/bundle.py) for tests.

The downloaded wheels are kept in the VM cache folder (``$APEST_VM_CACHE`` or
``.vmcache/``, ``bundle/``), so only the first run on a machine needs the package
index; later builds check the cached files against uv.lock's hashes and reuse them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BUNDLE_PY = REPO / "scripts" / "bundle.py"
INSTALL_SH = REPO / "scripts" / "install.sh"
VERSION: str = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
ARCHES = ("x86_64", "aarch64")


def cache_dir() -> Path:
    env = os.environ.get("APEST_VM_CACHE")
    return (Path(env) if env else REPO / ".vmcache") / "bundle"


def bundle_name(arch: str) -> str:
    return f"apest-{VERSION}-linux-{arch}"


def build(out: Path, arches: Sequence[str] = ARCHES) -> dict[str, Path]:
    """Build the bundles of ``arches`` into ``out``; their paths by architecture."""
    cmd = [sys.executable, str(BUNDLE_PY), "--out", str(out), "--cache", str(cache_dir())]
    for arch in arches:
        cmd += ["--arch", arch]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=False)
    assert proc.returncode == 0, f"scripts/bundle.py failed:\n{proc.stdout}\n{proc.stderr}"
    print(proc.stdout.strip())
    return {arch: out / f"{bundle_name(arch)}.tar.gz" for arch in arches}
