"""The fleet's estimates at a glance (``apest fleet --plot``).

Left: every wheel's estimate with its spread, one column per wheel position,
flagged wheels in red and labelled with their vehicle, the nominal constant and
its threshold band. Middle: every wheel's drift per 30 days with its standard
error, drifting wheels in red, for the wheels observed over enough days. Right:
the distribution of all estimates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from apest.fleet.run import FleetResult
from apest.plots import pyplot, save


def plot_fleet(result: FleetResult, out: str | Path) -> None:
    """Write the fleet figure (PNG, SVG or PDF, by the name's ending)."""
    plt = pyplot()

    rows = [r for r in result.rows if r["estimate_bar"] != ""]
    wheels = list(dict.fromkeys(r["wheel"] for r in result.rows))
    fig, (ax, dx, hx) = plt.subplots(
        1, 3, figsize=(16, 5), gridspec_kw={"width_ratios": [3, 2, 2]}, constrained_layout=True
    )
    nom, thr = result.nominal_bar, result.threshold_bar
    ax.axhspan(nom - thr, nom + thr, color="0.9", label=f"nominal {nom:g} ± {thr:g} bar")
    ax.axhline(nom, color="0.5", lw=1)
    vehicles = sorted({r["vehicle"] for r in rows})
    jitter = {v: (i / max(1, len(vehicles) - 1) - 0.5) * 0.5 for i, v in enumerate(vehicles)}

    def xpos(r: dict[str, Any]) -> float:
        """The row's x: its wheel's column, the vehicles spread across the column."""
        return wheels.index(r["wheel"]) + (jitter[r["vehicle"]] if len(vehicles) > 1 else 0.0)

    n_flag = _by_wheel(
        ax, rows, wheels, xpos, "estimate_bar", "spread_bar",
        lambda r: r["flag_others"] == 1 or r["flag_nominal"] == 1,
    )  # fmt: skip
    ax.set_ylabel("application pressure estimate (bar)")
    ax.set_title(
        f"{len(vehicles)} vehicles, {len(rows)} wheels with an estimate, "
        f"{n_flag} flagged (red, ± 1 spread)"
    )
    ax.plot([], [], "o", color="tab:red", label="flagged: off its other wheels or the nominal")
    ax.plot([], [], "o", color="tab:blue", label="within the threshold")
    ax.legend(loc="best", fontsize=8)
    _drift_panel(dx, result, wheels, xpos)
    values = [float(r["estimate_bar"]) for r in rows]
    if values:
        lo = math.floor(min(values) * 100) / 100
        bins = [lo + 0.01 * i for i in range(int((max(values) - lo) / 0.01) + 2)]
        hx.hist(values, bins=bins, color="tab:blue", alpha=0.8, edgecolor="white")
    hx.axvline(nom, color="0.5", lw=1)
    hx.set_xlabel("estimate (bar), 0.01 bar bins")
    hx.set_ylabel("wheels")
    hx.set_title("distribution of all estimates")
    hx.grid(alpha=0.3)
    save(fig, out, dpi=110)
    plt.close(fig)


def _by_wheel(
    axes: Any,
    rows: list[dict[str, Any]],
    wheels: list[str],
    xpos: Callable[[dict[str, Any]], float],
    key: str,
    err_key: str,
    is_flagged: Callable[[dict[str, Any]], bool],
) -> int:
    """Each row's ``key`` ± ``err_key`` in its wheel's column, flagged rows in red and
    labelled with their vehicle; returns how many were flagged."""
    n_flag = 0
    for r in rows:
        x, y, flagged = xpos(r), r[key], is_flagged(r)
        colour = "tab:red" if flagged else "tab:blue"
        axes.errorbar(x, y, yerr=r[err_key], fmt="o", color=colour, ms=5, capsize=3)
        if flagged:
            n_flag += 1
            axes.annotate(
                r["vehicle"],
                (x, y),
                xytext=(6, 0),
                textcoords="offset points",
                fontsize=8,
                color=colour,
                va="center",
            )
    axes.set_xticks(range(len(wheels)), wheels)
    axes.set_xlim(-0.7, len(wheels) - 0.3)
    axes.set_xlabel("wheel")
    axes.grid(axis="y", alpha=0.3)
    return n_flag


def _drift_panel(
    dx: Any, result: FleetResult, wheels: list[str], xpos: Callable[[dict[str, Any]], float]
) -> None:
    """Each wheel's drift per 30 days (± one standard error) by wheel position."""
    rows = [r for r in result.rows if r["drift_bar_per_30d"] != ""]
    lim = result.drift_bar
    dx.axhspan(-lim, lim, color="0.9", label=f"± {lim:g} bar per 30 days")
    dx.axhline(0.0, color="0.5", lw=1)
    n_flag = _by_wheel(
        dx, rows, wheels, xpos, "drift_bar_per_30d", "drift_se_bar_per_30d",
        lambda r: r["flag_drift"] == 1,
    )  # fmt: skip
    if not rows:
        dx.text(
            0.5,
            0.5,
            f"no wheel observed over {result.drift_min_days:g} days or more",
            transform=dx.transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
    dx.set_ylabel("drift of the observations (bar per 30 days)")
    dx.set_title(f"drift: {len(rows)} wheels with a trend, {n_flag} drifting (red, ± 1 s.e.)")
    dx.legend(loc="best", fontsize=8)
