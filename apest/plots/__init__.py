"""Figures: a replay report, a fleet table, the demo. The only part of apest that
imports matplotlib (the ``plot`` extra), and only when a figure is drawn.

>>> import apest.plots.report, apest.plots.fleet, apest.plots.demo  # no matplotlib yet
"""

from __future__ import annotations

from typing import Any

from apest.extras import require


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend, or :class:`~apest.extras.MissingExtra`."""
    matplotlib = require("matplotlib", "plot")
    matplotlib.use("Agg")
    return require("matplotlib.pyplot", "plot")
