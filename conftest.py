"""pytest's setup for the whole checkout, the doctests in apest/ as the tests in tests/.

The DBC layout cache (apest/io/layout.py) of a test run is the run's own directory, not
the user's ~/.cache: every test and doctest reads and writes it there, and the commands
the tests start inherit it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def _layout_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    if "APEST_CACHE_DIR" in os.environ:
        yield
        return
    os.environ["APEST_CACHE_DIR"] = str(tmp_path_factory.mktemp("apest-cache"))
    yield
    del os.environ["APEST_CACHE_DIR"]
