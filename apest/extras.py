"""Optional dependencies (the extras ``plot``, ``fleet``, ``parquet``), imported on demand.

A feature that needs one calls :func:`require`; without the package installed it
raises :class:`MissingExtra`, which the command line prints as one line naming
the package and the extra to install, with exit code 2. Commands require what they
will need before their work (a fleet's figure, the demo's), not after it.

>>> require("json", "plot").__name__
'json'
>>> try:
...     require("no_such_package_xyz", "plot")
... except MissingExtra as exc:
...     print(exc)
no_such_package_xyz is not installed: pip install 'apest[plot]'
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: the extras of pyproject.toml and the packages each brings
EXTRAS = {"plot": ("matplotlib",), "fleet": ("dask", "distributed"), "parquet": ("pyarrow",)}


class MissingExtra(ImportError):
    """An optional package a feature needs is not installed."""

    def __init__(self, package: str, extra: str) -> None:
        super().__init__(f"{package} is not installed: pip install 'apest[{extra}]'")
        self.package = package
        self.extra = extra


def require(module: str, extra: str) -> ModuleType:
    """Import ``module`` (e.g. ``"matplotlib.pyplot"``), or raise :class:`MissingExtra`."""
    top = module.partition(".")[0]
    try:
        importlib.import_module(top)  # the package first: a cached submodule proves nothing
        return importlib.import_module(module)
    except ImportError as exc:
        if exc.name is not None and exc.name.partition(".")[0] != top:
            raise  # the package is there, but something it needs is broken: show that
        raise MissingExtra(top, extra) from None
