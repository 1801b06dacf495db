"""Trucks no test has seen: other random streams and wider parameter ranges.

``apest simulate --holdout`` (and ``bench/accuracy.py --holdout``) draws each run
from a random stream keyed by the seed *and* a holdout key, so no seed of the
ordinary runs (which the tests and the benchmark's tables use) ever gives the same
truck or drive; and it widens every ``[low, high]`` range of the scenario by
:data:`WIDEN` of its width on each side, so the parameters also fall outside what
the estimator was tuned on. A widened range keeps its sign (a range of positive
values stays above half its low end) and a range within [0, 1] stays within it.
Fixed values, weights and probabilities are left as they are.

>>> widen_spec((0.30, 0.60))
(0.24, 0.66)
>>> widen_spec((1.0, 10.0)), widen_spec((-0.03, 0.03)), widen_spec((0.55, 0.95)), widen_spec(2.0)
((0.5, 11.8), (-0.042, 0.042), (0.47, 1.0), 2.0)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from apest.sim.scenarios import TABLES, Scenario, Spec

#: each side of a range moves out by this fraction of its width
WIDEN = 0.2
#: mixed into the seed of every holdout run ("HOLD")
HOLDOUT_KEY = 0x484F4C44


def widen_spec(spec: Spec) -> Spec:
    """A ``(low, high)`` range widened (see the module doc); a fixed value as it is."""
    if not isinstance(spec, tuple):
        return spec
    lo, hi = spec
    pad = WIDEN * (hi - lo)
    new_lo, new_hi = lo - pad, hi + pad
    if lo > 0.0:
        new_lo = max(new_lo, 0.5 * lo)
    elif lo == 0.0:
        new_lo = 0.0
    if hi < 0.0:
        new_hi = min(new_hi, 0.5 * hi)
    elif hi == 0.0:
        new_hi = 0.0
    if lo >= 0.0 and hi <= 1.0:
        new_lo, new_hi = max(new_lo, 0.0), min(new_hi, 1.0)
    return (round(new_lo, 12), round(new_hi, 12))


def _widen_table(table: Any) -> Any:
    changes = {}
    for f in dataclasses.fields(table):
        value = getattr(table, f.name)
        is_range = isinstance(value, tuple) and len(value) == 2
        if is_range and all(isinstance(v, float) for v in value):
            changes[f.name] = widen_spec(value)
    return dataclasses.replace(table, **changes)


def holdout_scenario(sc: Scenario) -> Scenario:
    """``sc`` with every range widened; its name says so."""
    tables = {name: _widen_table(getattr(sc, name)) for name in TABLES}
    return dataclasses.replace(sc, name=f"{sc.name}+holdout", **tables)


def root_rng(seed: int, holdout: bool = False) -> np.random.Generator:
    """The run's root random stream: the seed's own, or its holdout twin."""
    return np.random.default_rng([seed, HOLDOUT_KEY] if holdout else seed)
