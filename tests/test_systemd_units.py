"""systemd/apest.service passes ``systemd-analyze verify`` and keeps its promises.

``verify`` checks that ExecStart's program exists, so the test verifies a copy
whose ExecStart runs this checkout's installed ``apest`` (the venv's) instead of
/opt/apest/bin/apest. Skipped only where systemd-analyze is missing (Debian
package ``systemd``), and never under ``make test``, whose CI installs it; the
offline security check only where systemd is older than 250, which lacks it.
"""

from __future__ import annotations

import configparser
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNITS = REPO / "systemd"
ANALYZE = shutil.which("systemd-analyze")
# make test (APEST_REQUIRE_VM=1) runs where .ci/run installed systemd: no skip there
needs_analyze = pytest.mark.skipif(
    ANALYZE is None and not os.environ.get("APEST_REQUIRE_VM"),
    reason="systemd-analyze not installed (Debian package systemd)",
)
#: the first systemd whose `systemd-analyze security` has --offline
OFFLINE_SECURITY_SINCE = 250


def systemd_version() -> int:
    """The major version `systemd-analyze --version` prints ("systemd 252 (252.39-1)")."""
    out = run_analyze("--version").stdout
    m = re.match(r"systemd (\d+)", out)
    assert m, f"systemd-analyze --version printed {out[:200]!r}"
    return int(m.group(1))


def installed_apest() -> str:
    exe = Path(sys.executable).parent / "apest"
    found = str(exe) if exe.exists() else shutil.which("apest")
    if found is None:
        assert not os.environ.get("APEST_REQUIRE_VM"), "make test installed no apest script"
        pytest.skip("no installed apest script (pip install -e . first)")
    return found


def unit_copy(tmp_path: Path) -> Path:
    text = (UNITS / "apest.service").read_text()
    assert "ExecStart=/opt/apest/bin/apest run " in text
    out = tmp_path / "apest.service"
    out.write_text(text.replace("/opt/apest/bin/apest", installed_apest()))
    return out


def directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z]+)=(.*)$", line)
        if m:
            out.setdefault(m.group(1), []).append(m.group(2).strip())
    return out


def run_analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None, (
        "systemd-analyze is missing (make test needs Debian package systemd)"
    )
    return subprocess.run(
        [ANALYZE, *args], capture_output=True, text=True, timeout=120, check=False
    )


@needs_analyze
def test_unit_verifies_cleanly(tmp_path: Path) -> None:
    unit = unit_copy(tmp_path)
    res = run_analyze("verify", "--man=no", str(unit))
    assert res.returncode == 0, res.stderr
    # verify exits 0 on directives it merely ignores: any word about our file fails
    ours = [ln for ln in (res.stdout + res.stderr).splitlines() if "apest.service" in ln]
    assert not ours, "\n".join(ours)


@needs_analyze
def test_verify_catches_a_bad_unit(tmp_path: Path) -> None:
    """The check above can fail: a typo and a missing program are reported."""
    unit = unit_copy(tmp_path)
    unit.write_text(unit.read_text().replace("Type=notify", "Type=notiffy"))
    res = run_analyze("verify", "--man=no", str(unit))
    assert "notiffy" in res.stdout + res.stderr
    res = run_analyze("verify", "--man=no", str(UNITS / "apest.service"))
    assert res.returncode != 0 or "/opt/apest/bin/apest" in res.stderr


@needs_analyze
def test_security_exposure_is_low(tmp_path: Path) -> None:
    version = systemd_version()
    if version < OFFLINE_SECURITY_SINCE:  # the environment lacks the check: nothing else
        pytest.skip(f"systemd {version} has no `systemd-analyze security --offline`")
    res = run_analyze("security", "--offline=yes", "--no-pager", str(unit_copy(tmp_path)))
    m = re.search(r"Overall exposure level for apest\.service: ([0-9.]+)", res.stdout)
    assert m is not None, f"no exposure level for the unit: {res.stdout[-300:]} {res.stderr[-300:]}"
    # the unit's measured exposure: a change that loosens its sandboxing fails here
    assert float(m.group(1)) <= 1.2, res.stdout


def test_unit_promises() -> None:
    d = directives((UNITS / "apest.service").read_text())
    one = {k: v[-1] for k, v in d.items()}
    assert one["Type"] == "notify"
    assert one["Restart"] == "on-failure"
    assert int(one["WatchdogSec"]) > 0
    assert one["StateDirectory"] == "apest" and one["ConfigurationDirectory"] == "apest"
    assert one["CacheDirectory"] == "apest"  # the DBC layout cache (apest/io/layout.py)
    assert one["DynamicUser"] == "yes" and one["NoNewPrivileges"] == "yes"
    assert one["CapabilityBoundingSet"] == ""
    assert one["ProtectSystem"] == "strict"
    assert set(one["RestrictAddressFamilies"].split()) == {"AF_CAN", "AF_UNIX", "AF_NETLINK"}
    assert "PrivateNetwork" not in d  # CAN interfaces live in the host's network namespace
    assert "@system-service" in d["SystemCallFilter"]
    assert "--channel ${APEST_CHANNEL}" in one["ExecStart"]
    assert one["ExecReload"].endswith("-HUP $MAINPID")


@pytest.mark.parametrize(
    ("name", "section", "key", "value"),
    [
        ("vcan0.netdev", "NetDev", "Kind", "vcan"),
        ("vcan0.netdev", "NetDev", "Name", "vcan0"),
        ("vcan0.network", "Match", "Name", "vcan0"),
        ("can0.network.example", "CAN", "BitRate", "500K"),
    ],
)
def test_network_files(name: str, section: str, key: str, value: str) -> None:
    cp = configparser.ConfigParser(strict=True, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string((UNITS / name).read_text())
    assert cp[section][key] == value
