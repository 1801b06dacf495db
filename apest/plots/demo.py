"""The demo's figure, drawn like the thesis's Figures 19-21 (``apest demo``).

The chamber pressure (top), the aligned acceleration against the pre-braking
reference mean with the points of deviation marked (middle), and every
observation with the estimate after it, event by event, against the true
application pressure (bottom).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from apest.plots import pyplot, save
from apest.sim.loop import T0  # the simulator's log starts here

COLOURS = {"FL": "tab:blue", "FR": "tab:orange", "RL": "tab:green", "RR": "tab:red"}


def _window(truth: dict[str, Any], duration_s: float) -> tuple[float, float]:
    """A stretch with a few brake events for the time plots (thesis Fig. 19 shows ~350 s)."""
    events = [e for e in truth["events"] if not e["must_reject"]] or truth["events"]
    if not events:
        return 0.0, min(duration_s, 120.0)
    first = max(0, min(len(events) - 1, 1))
    a = events[first]["t_start"] - T0 - 8.0
    last = events[min(len(events) - 1, first + 3)]
    return max(0.0, a), min(duration_s, last["t_end"] - T0 + 4.0)


def plot(
    path: Path, truth: dict[str, Any], report: dict[str, Any], trace: dict[str, Any], wheel: str
) -> None:
    """Write the three-panel figure (Agg backend, no display needed)."""
    import numpy as np

    plt = pyplot()

    t = np.asarray(trace["t"]) - T0
    a, b = _window(truth, float(truth["duration_s"]))
    m = (t >= a) & (t <= b)
    tr = trace[wheel]
    obs = report["wheels"][wheel]["observations"]
    obs_in = [o for o in obs if a <= o["t"] - T0 <= b]
    truth_pa = truth["wheels"][wheel]["application_pressure_bar"]

    fig, (ax1, ax2, ax3) = plt.subplots(
        3, 1, figsize=(13, 11), gridspec_kw={"height_ratios": [1.0, 1.3, 1.3]}
    )
    fig.suptitle(
        f"apest demo: {truth['scenario']} seed {truth['seed']}, "
        f"{float(truth['duration_s']) / 60:.0f} min, profile {report.get('profile', '?')}",
        fontsize=13,
    )
    # top: pressure (thesis Fig. 19, top)
    ax1.plot(t[m], np.asarray(tr["pressure"])[m], color=COLOURS[wheel], lw=1.2, label="pressure")
    ax1.axhline(truth_pa, color="k", ls=":", lw=1, label=f"true application {truth_pa:.3f} bar")
    if obs_in:
        ax1.plot(
            [o["t"] - T0 for o in obs_in],
            [o["pressure_bar"] for o in obs_in],
            "k*",
            ms=11,
            label="pressure at the point of deviation",
        )
    ax1.set_ylabel("chamber pressure (bar)")
    ax1.set_title(f"{wheel} wheel: air pressure when braking", fontsize=11)
    ax1.set_xlim(a, b)
    ax1.legend(loc="upper right", fontsize=9)
    ax1.grid(alpha=0.3)

    # middle: aligned acceleration and the reference mean (thesis Fig. 19-20, bottom)
    acc = np.asarray(tr["accel"])[m]
    ref = np.asarray(tr["ref_mean"])[m]
    std = np.asarray(tr["ref_std"])[m]
    ax2.plot(t[m], acc, color="tab:green", lw=0.8, label="acceleration")
    ax2.plot(t[m], ref, "k--", lw=1.2, label="mean roll acceleration")
    ok = np.isfinite(ref) & np.isfinite(std)
    ax2.fill_between(
        t[m], ref - 3 * std, ref + 3 * std, where=ok, color="grey", alpha=0.25, label="±3σ"
    )
    if obs_in:
        idx = np.searchsorted(t, [o["t"] - T0 for o in obs_in])
        idx = np.clip(idx, 0, len(t) - 1)
        ax2.plot(t[idx], np.asarray(tr["accel"])[idx], "k*", ms=11, label="point of deviation")
    onsets = [e["onset_t"][wheel] - T0 for e in truth["events"] if wheel in e["onset_t"]]
    for i, o in enumerate(x for x in onsets if a <= x <= b):
        ax2.axvline(
            o, color="tab:purple", lw=0.8, alpha=0.7, label="true onset" if i == 0 else None
        )
    finite = acc[np.isfinite(acc)]
    if finite.size:
        lo, hi = np.percentile(finite, [0.5, 99.5])
        pad = 0.15 * (hi - lo + 0.05)
        ax2.set_ylim(lo - pad, hi + pad)
    ax2.set_xlim(a, b)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("acceleration (m/s²)")
    ax2.set_title("acceleration deviating from the pre-braking mean", fontsize=11)
    ax2.legend(loc="lower left", fontsize=9, ncol=3)
    ax2.grid(alpha=0.3)

    # bottom: the estimate event by event against the truth (thesis Fig. 21)
    for w in report["wheels"]:
        wo = report["wheels"][w]["observations"]
        colour = COLOURS.get(w, "tab:gray")
        pa = truth["wheels"][w]["application_pressure_bar"]
        ax3.axhline(pa, color=colour, ls=":", lw=1.2)
        if not wo:
            continue
        n = np.arange(1, len(wo) + 1)
        ax3.plot(n, [o["pressure_bar"] for o in wo], "o", color=colour, ms=4, alpha=0.6)
        ax3.step(
            n,
            [o["estimate_bar"] for o in wo],
            where="post",
            color=colour,
            lw=1.8,
            label=f"{w}: estimate (truth {pa:.3f} dotted)",
        )
    ax3.set_xlabel("accepted observation (event by event)")
    ax3.set_ylabel("application pressure (bar)")
    ax3.set_title("estimate (line) and observations (dots) against the truth", fontsize=11)
    ax3.legend(loc="upper right", fontsize=9, ncol=2)
    ax3.grid(alpha=0.3)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    save(fig, path, dpi=90)
    plt.close(fig)
