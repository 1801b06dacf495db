"""Figures: a replay report, a fleet table, the demo. The only part of apest that
imports matplotlib (the ``plot`` extra), and only when a figure is drawn.

>>> import apest.plots.report, apest.plots.fleet, apest.plots.demo  # no matplotlib yet
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from apest.extras import require
from apest.io.atomic import AtomicOutput

#: what a figure's name may end in, and the format each gives
FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend, or :class:`~apest.extras.MissingExtra`."""
    matplotlib = require("matplotlib", "plot")
    matplotlib.use("Agg")
    return require("matplotlib.pyplot", "plot")


def save(fig: Any, out: str | Path, dpi: int) -> None:
    """Write ``fig`` to ``out`` whole or not at all, in the format its name ends in
    (:data:`FORMATS`; PNG for any other name)."""
    fmt = FORMATS.get(Path(out).suffix.lower(), "png")
    with AtomicOutput(out, binary=True) as fh:
        fig.savefig(fh, format=fmt, dpi=dpi)
