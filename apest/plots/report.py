"""A replay report as the thesis draws it (``apest report REPORT.json --plot FILE.png``).

One panel per wheel: each accepted observation (the pressure at the point of
deviation) against the log's time, the estimate after each of them (the
recursive filter's path), the final estimate with its one-spread band, and the
rejected events along the bottom, marked by reason. Any report that follows
docs/interface.md will do; the keys beyond it (spread, the estimate after each
observation) are drawn when present. Without ``--plot`` the command prints the
per-wheel table.

    apest replay drive.log --json drive.json
    apest report drive.json --plot drive.png
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from apest.plots import pyplot, save

#: marker and colour per rejection reason (others get the last style)
_REASON_STYLE: dict[str, tuple[str, str]] = {
    "abs_active": ("v", "tab:red"),
    "retarder_active": ("s", "tab:purple"),
    "exhaust_brake_active": ("D", "tab:brown"),
    "turning": ("<", "tab:orange"),
    "accelerator_pressed": ("^", "tab:pink"),
    "clutch_closed": ("p", "tab:olive"),
    "speed_out_of_range": ("h", "tab:cyan"),
    "stale_inputs": ("x", "0.3"),
    "missing_inputs": ("x", "0.5"),
}
_OTHER_STYLE = ("X", "0.6")


def _times(report: dict[str, Any]) -> list[float]:
    out = []
    for w in report["wheels"].values():
        out += [float(o["t"]) for o in w.get("observations", []) if o.get("t") is not None]
        out += [float(e["t"]) for e in w.get("rejected_events", []) if e.get("t") is not None]
    return out


def plot_report(
    report: dict[str, Any], out: str | Path, *, title: str | None = None
) -> dict[str, dict[str, int]]:
    """Write the per-wheel figure of a replay report: PNG, SVG or PDF (matplotlib Agg).

    Returns what each panel shows: ``{"FL": {"observations": 4, "rejected": 12}, ...}``.
    """
    plt = pyplot()
    from matplotlib.lines import Line2D

    wheels = report["wheels"]
    names = list(wheels)
    times = _times(report)
    t0 = min(times) if times else 0.0
    span = (max(times) - t0) if times else 0.0
    unit, div = ("min", 60.0) if span > 600 else ("s", 1.0)
    cols = 2 if len(names) > 1 else 1
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(7 * cols, 3.6 * rows + 0.6), sharex=True, squeeze=False
    )
    flat = [a for row in axes for a in row]
    reasons_seen: dict[str, int] = {}
    drawn: dict[str, dict[str, int]] = {}
    pressures = [
        float(o["pressure_bar"]) for w in wheels.values() for o in w.get("observations", [])
    ] + [float(w["estimate_bar"]) for w in wheels.values() if w.get("estimate_bar") is not None]
    lo = min(pressures) if pressures else 0.0
    hi = max(pressures) if pressures else 1.0
    pad = max(0.05, 0.15 * (hi - lo))
    ylim = (lo - 2 * pad, hi + pad)  # room below for the rejected events' strip
    for ax, name in zip(flat, names, strict=False):
        w = wheels[name]
        obs = w.get("observations", [])
        rej = w.get("rejected_events", [])
        x = [(float(o["t"]) - t0) / div for o in obs]
        p = [float(o["pressure_bar"]) for o in obs]
        est = w.get("estimate_bar")
        spread = w.get("spread_bar")
        if est is not None:
            if spread:
                ax.axhspan(est - spread, est + spread, color="tab:green", alpha=0.15, lw=0)
            ax.axhline(est, color="tab:green", lw=1.5, ls="--")
        if obs and all("estimate_bar" in o for o in obs):
            ax.step(
                x, [float(o["estimate_bar"]) for o in obs], where="post", color="tab:green", lw=1.2
            )
        ax.plot(x, p, "o", color="tab:blue", ms=6, zorder=3)
        drawn[name] = {"observations": len(x), "rejected": 0}
        strip = ax.get_xaxis_transform()  # x in data, y in axes fraction
        for e in rej:
            if e.get("t") is None:
                continue
            drawn[name]["rejected"] += 1
            reason = str(e.get("reason"))
            reasons_seen[reason] = reasons_seen.get(reason, 0) + 1
            m, c = _REASON_STYLE.get(reason, _OTHER_STYLE)
            ax.plot((float(e["t"]) - t0) / div, 0.06, m, color=c, ms=7, transform=strip, zorder=3)
        head = f"{name}: {w.get('state', '?')}"
        if est is not None:
            head += f", estimate {est:.3f}" + (f" ± {spread:.3f}" if spread else "") + " bar"
        head += f"; {len(obs)} observations, {len(rej)} rejected"
        ax.set_title(head, fontsize=10, loc="left")
        ax.set_ylim(*ylim)
        ax.grid(alpha=0.3)
        if not obs:
            ax.text(0.5, 0.5, "no accepted observation", transform=ax.transAxes, ha="center")
    for ax in flat[len(names) :]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("pressure (bar)")
    start = datetime.fromtimestamp(t0, UTC).strftime("%Y-%m-%d %H:%M:%S UTC") if times else "-"
    for ax in axes[-1]:
        ax.set_xlabel(f"time ({unit}) since {start}")
    handles = [
        Line2D(
            [], [], marker="o", ls="", color="tab:blue", label="observation (pressure at onset)"
        ),
        Line2D([], [], color="tab:green", lw=1.2, label="estimate after each observation"),
        Line2D([], [], color="tab:green", ls="--", label="final estimate ± spread"),
    ]
    for reason in sorted(reasons_seen):
        m, c = _REASON_STYLE.get(reason, _OTHER_STYLE)
        handles.append(Line2D([], [], marker=m, ls="", color=c, label=f"rejected: {reason}"))
    fig.legend(
        handles=handles, loc="lower center", ncol=min(4, len(handles)), fontsize=8, frameon=False
    )
    log = Path(str(report.get("log", ""))).name
    fig.suptitle(
        title
        or f"{log}  (profile {report.get('profile', '?')}, apest {report.get('apest_version')})",
        fontsize=11,
    )
    legend_rows = math.ceil(len(handles) / 4)
    fig.tight_layout(rect=(0, 0.035 * legend_rows + 0.01, 1, 1))
    save(fig, out, dpi=110)
    plt.close(fig)
    return drawn
