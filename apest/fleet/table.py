"""The fleet table: one row per vehicle and wheel, its flags and drifts, as CSV or Parquet.

A wheel is flagged when it deviates by more than a threshold from the median of
the vehicle's other wheels, or from the nominal constant the filter starts from.
A wheel's brake drifting over the months is the maintenance signal: the
least-squares line through the daily means of its accepted observations
(:class:`Trend`) gives its drift per 30 days with a standard error, and a wheel
is flagged when the drift is both material and clear of the noise (three
standard errors), given observations on five days or more spanning enough days.
docs/fleet.md describes the columns.

>>> f = flags({"FL": 0.40, "FR": 0.41, "RL": 0.60, "RR": 0.42}, nominal=0.4, threshold=0.05)
>>> [f[w]["flag_others"] for w in f], f["RL"]["others_median_bar"], f["RL"]["dev_nominal_bar"]
([0, 0, 1, 0], 0.41, 0.2)
"""

from __future__ import annotations

import csv
import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from apest.extras import require
from apest.io.atomic import AtomicOutput

#: the CSV columns, in order (docs/fleet.md)
COLUMNS = (
    "vehicle",
    "wheel",
    "estimate_bar",
    "spread_bar",
    "observations",
    "rejected",
    "state",
    "logs",
    "t_first",
    "t_last",
    "t_first_utc",
    "t_last_utc",
    "others_median_bar",
    "dev_others_bar",
    "flag_others",
    "dev_nominal_bar",
    "flag_nominal",
    "obs_days",
    "obs_span_days",
    "drift_bar_per_30d",
    "drift_se_bar_per_30d",
    "flag_drift",
)

#: the columns :func:`flags` fills (empty where a figure is not known)
FLAG_COLUMNS = COLUMNS[COLUMNS.index("others_median_bar") : COLUMNS.index("obs_days")]
DRIFT_COLUMNS = COLUMNS[COLUMNS.index("obs_days") :]

#: a drift is given from observations on at least this many days (``flag_drift``)
MIN_DRIFT_DAYS = 5
#: the defaults of ``--drift-bar`` (bar per 30 days) and ``--drift-min-days``
DRIFT_BAR, DRIFT_MIN_DAYS = 0.05, 7.0


@dataclass
class VehicleResult:
    """What a vehicle's replay gave: per-wheel figures, problems, the logs' span."""

    vehicle: str
    wheels: dict[str, dict[str, Any]] = field(default_factory=dict)
    problems: list[tuple[str, str]] = field(default_factory=list)
    logs: int = 0
    t_first: float | None = None
    t_last: float | None = None


@dataclass
class Trend:
    """The drift of a wheel's observations: the least-squares line through its daily
    means (UTC days) against time.

    Daily means, not the single observations: the observations of one day share its
    conditions (load, temperature, the roads driven), so their errors are not
    independent, and a line through them all would claim a standard error many
    times too small (a steady brake over three 2-minute drives came out "drifting"
    at 4.5 standard errors). The day is the unit the errors are independent over,
    and the residuals of the daily means give the standard error honestly. Only
    per-day sums are kept: months of observations never sit in memory.

    >>> tr = Trend()
    >>> for day, p in [(0, 0.40), (10, 0.46), (20, 0.50)]:
    ...     tr.add(day * 86400.0 + 3600.0, p)
    >>> slope, se = tr.drift()
    >>> round(slope, 6), round(se, 6), tr.days, tr.span_s / 86400
    (0.15, 0.017321, 3, 20.0)
    """

    #: per UTC day: (observations, sum of their times since the day began, sum of p)
    by_day: dict[int, tuple[int, float, float]] = field(default_factory=dict)
    t_min: float = math.inf
    t_max: float = -math.inf

    def add(self, t: float, p: float) -> None:
        day = math.floor(t / 86400.0)
        n, st, sp = self.by_day.get(day, (0, 0.0, 0.0))
        self.by_day[day] = (n + 1, st + (t - day * 86400.0), sp + p)
        self.t_min, self.t_max = min(self.t_min, t), max(self.t_max, t)

    @property
    def days(self) -> int:
        """Days with an observation."""
        return len(self.by_day)

    @property
    def count(self) -> int:
        """Observations added."""
        return sum(n for n, _, _ in self.by_day.values())

    @property
    def span_s(self) -> float:
        return self.t_max - self.t_min if self.by_day else 0.0

    def drift(self) -> tuple[float, float] | None:
        """The slope in bar per 30 days and its standard error, or None below three
        days (no residual to judge the line by)."""
        if len(self.by_day) < 3:
            return None
        # times in days since the first day, so nothing large cancels
        first = min(self.by_day)
        pts = [(d - first + st / n / 86400.0, sp / n) for d, (n, st, sp) in self.by_day.items()]
        k = len(pts)
        mt = math.fsum(t for t, _ in pts) / k
        mp = math.fsum(p for _, p in pts) / k
        ctt = math.fsum((t - mt) ** 2 for t, _ in pts)
        ctp = math.fsum((t - mt) * (p - mp) for t, p in pts)
        slope = ctp / ctt
        ss = math.fsum((p - mp - slope * (t - mt)) ** 2 for t, p in pts)
        se = math.sqrt(ss / (k - 2) / ctt)
        return slope * 30.0, se * 30.0


def flags(
    estimates: dict[str, float | None], *, nominal: float, threshold: float
) -> dict[str, dict[str, Any]]:
    """Per wheel: the median of the vehicle's other wheels, the deviations, the two flags.

    A wheel without an estimate gets no figures; a vehicle with one estimate has
    no other wheels to compare with.
    """
    out: dict[str, dict[str, Any]] = {}
    for name, est in estimates.items():
        row: dict[str, Any] = dict.fromkeys(FLAG_COLUMNS, "")
        if est is not None:
            others = [v for k, v in estimates.items() if k != name and v is not None]
            if others:
                med = statistics.median(others)
                row["others_median_bar"] = round(med, 6)
                row["dev_others_bar"] = round(est - med, 6)
                row["flag_others"] = int(abs(est - med) > threshold)
            row["dev_nominal_bar"] = round(est - nominal, 6)
            row["flag_nominal"] = int(abs(est - nominal) > threshold)
        out[name] = row
    return out


def drift_flags(
    days: int, span_s: float, drift: tuple[float, float] | None, *, limit: float, min_days: float
) -> dict[str, Any]:
    """The drift columns of one wheel: the drift is given for observations on at
    least :data:`MIN_DRIFT_DAYS` days spanning ``min_days`` or more (a line through
    a few days says little about months), and flagged when it exceeds ``limit`` bar
    per 30 days and three standard errors.

    >>> drift_flags(6, 20 * 86400.0, (0.15, 0.03), limit=0.05, min_days=7.0)["flag_drift"]
    1
    >>> drift_flags(6, 20 * 86400.0, (0.15, 0.06), limit=0.05, min_days=7.0)["flag_drift"]
    0
    >>> drift_flags(6, 86400.0, (0.15, 0.03), limit=0.05, min_days=7.0)["drift_bar_per_30d"]
    ''
    """
    row: dict[str, Any] = dict.fromkeys(DRIFT_COLUMNS, "")
    row["obs_days"] = days
    row["obs_span_days"] = round(span_s / 86400.0, 3)
    if drift is not None and days >= MIN_DRIFT_DAYS and span_s >= min_days * 86400.0:
        slope, se = drift
        row["drift_bar_per_30d"] = round(slope, 6)
        row["drift_se_bar_per_30d"] = round(se, 6)
        row["flag_drift"] = int(abs(slope) > limit and abs(slope) > 3.0 * se)
    return row


def flagged(row: dict[str, Any]) -> bool:
    """Whether a table row has any flag set."""
    return any(row[k] == 1 for k in ("flag_others", "flag_nominal", "flag_drift"))


def _utc(t: float | None) -> str:
    if t is None:
        return ""
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def table(
    results: Iterable[VehicleResult],
    *,
    nominal: float,
    threshold: float,
    drift_bar: float = DRIFT_BAR,
    drift_min_days: float = DRIFT_MIN_DAYS,
) -> list[dict[str, Any]]:
    """The CSV rows, sorted by vehicle, wheels in the vehicle's own order."""
    rows = []
    for res in sorted(results, key=lambda r: r.vehicle):
        fl = flags(
            {k: w["estimate_bar"] for k, w in res.wheels.items()},
            nominal=nominal,
            threshold=threshold,
        )
        for name, w in res.wheels.items():
            rows.append(
                {
                    "vehicle": res.vehicle,
                    "wheel": name,
                    "estimate_bar": "" if w["estimate_bar"] is None else w["estimate_bar"],
                    "spread_bar": w["spread_bar"],
                    "observations": w["observations"],
                    "rejected": w["rejected"],
                    "state": w["state"],
                    "logs": res.logs,
                    "t_first": "" if res.t_first is None else f"{res.t_first:.6f}",
                    "t_last": "" if res.t_last is None else f"{res.t_last:.6f}",
                    "t_first_utc": _utc(res.t_first),
                    "t_last_utc": _utc(res.t_last),
                    **fl[name],
                    **drift_flags(
                        w["days"], w["span_s"], w["drift"], limit=drift_bar, min_days=drift_min_days
                    ),
                }
            )
    return rows


def write_csv(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    """The table as CSV, written whole or not at all (:class:`~apest.io.atomic.AtomicOutput`)."""
    with AtomicOutput(out, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        w.writerows(rows)


#: each column's type in Parquet (:func:`write_parquet`)
PARQUET_KINDS = {
    **dict.fromkeys(("vehicle", "wheel", "state"), "str"),
    **dict.fromkeys(("observations", "rejected", "logs", "obs_days"), "int"),
    **dict.fromkeys(("flag_others", "flag_nominal", "flag_drift"), "flag"),
    **dict.fromkeys(("t_first_utc", "t_last_utc"), "time"),
}


#: what a Parquet table needs: the module and the extra that brings it
PARQUET_EXTRA = ("pyarrow.parquet", "parquet")


def _pyarrow() -> tuple[Any, Any]:
    """pyarrow and pyarrow.parquet (untyped: kept Any), or
    :class:`~apest.extras.MissingExtra`."""
    pq: Any = require(*PARQUET_EXTRA)
    pa: Any = require("pyarrow", "parquet")
    return pa, pq


def write_parquet(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    """The table as Parquet, typed: text, 64-bit integers and floats, booleans for
    the flags, UTC timestamps for the ``*_utc`` columns; an empty CSV cell is null."""
    pa, pq = _pyarrow()
    types = {
        "str": pa.string(),
        "int": pa.int64(),
        "float": pa.float64(),
        "flag": pa.bool_(),
        "time": pa.timestamp("ms", tz="UTC"),  # Parquet has no seconds unit
    }

    def value(kind: str, v: Any) -> Any:
        if v == "" or v is None:
            return None
        if kind == "time":
            return datetime.fromisoformat(str(v).replace("Z", "+00:00"))
        return {"str": str, "int": int, "float": float, "flag": bool}[kind](v)

    kinds = [(c, PARQUET_KINDS.get(c, "float")) for c in COLUMNS]
    schema = pa.schema([(c, types[k]) for c, k in kinds])
    arrays = [pa.array([value(k, r[c]) for r in rows], type=types[k]) for c, k in kinds]
    with AtomicOutput(out, binary=True) as fh:
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), fh)


def is_parquet(out: str | Path) -> bool:
    """Whether the table goes to ``out`` as Parquet (a ``.parquet`` name), not CSV."""
    return str(out).lower().endswith(".parquet")


def is_table(path: str | Path) -> bool:
    """Whether an existing file is a table :func:`write_table` wrote (its CSV header, or
    Parquet's magic bytes): one an earlier run left among the logs may be replaced."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(",".join(COLUMNS)) + 2)
    except OSError:
        return False
    return head.startswith(b"PAR1") or head.rstrip(b"\r\n") == ",".join(COLUMNS).encode()


def write_table(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    """CSV, or Parquet for a ``.parquet`` name."""
    if is_parquet(out):
        write_parquet(rows, out)
    else:
        write_csv(rows, out)
