"""Shared fixtures of the VM tests: skip cleanly where no VM can be booted."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vmharness


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "vm: boots a QEMU VM with real SocketCAN (slow)")


@pytest.fixture(scope="session")
def vm_ready() -> None:
    """Skip unless qemu, a Debian kernel with vcan, busybox and can-utils are here; under
    ``make test`` (APEST_REQUIRE_VM=1, which CI runs after installing them) fail instead,
    so a VM that cannot boot is never a quiet skip."""
    required = bool(os.environ.get("APEST_REQUIRE_VM"))
    if os.environ.get("APEST_SKIP_VM") and not required:
        pytest.skip("APEST_SKIP_VM is set")
    reason = vmharness.unavailable_reason()
    if reason:
        if required:
            pytest.fail(f"VM harness unavailable under make test: {reason}")
        pytest.skip(f"VM harness unavailable: {reason}")
