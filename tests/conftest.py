"""Test-wide setup: make the helpers in tests/ (``synthlog``) importable, and a rig
that drives the estimator core by hand for the event-logic tests."""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import Phase, settings

from apest.core.estimator import Estimator
from apest.core.event import EventResult
from apest.core.inputs import InputName
from apest.core.params import (
    DerivativeParams,
    EstimatorParams,
    EventParams,
    FilterParams,
    ReferenceParams,
    WecoParams,
    WheelSpec,
)
from apest.core.wheel import WheelEstimator

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

# The planted-bug and mutation runs (make mutants, make mutation) only need to know that
# a property fails, not its smallest example: no shrinking, and no example database.
if os.environ.get("APEST_NO_SHRINK"):
    settings.register_profile(
        "no_shrink", phases=(Phase.explicit, Phase.reuse, Phase.generate), database=None
    )
    settings.load_profile("no_shrink")


_OWN_CACHE: list[str] = []


def pytest_configure(config: pytest.Config) -> None:
    """The DBC layout cache (apest/io/layout.py) of a test run is its own directory, not
    the user's ~/.cache: for the tests, the doctests in apest/ (this conftest is loaded
    at the start when tests/ is among pytest's arguments, as in ``make test``) and the
    commands they start, which inherit it."""
    if "APEST_CACHE_DIR" not in os.environ:
        _OWN_CACHE.append(tempfile.mkdtemp(prefix="apest-cache-"))
        os.environ["APEST_CACHE_DIR"] = _OWN_CACHE[0]


def pytest_unconfigure(config: pytest.Config) -> None:
    for d in _OWN_CACHE:
        shutil.rmtree(d, ignore_errors=True)
        os.environ.pop("APEST_CACHE_DIR", None)


# -- a hand-driven estimator rig for the event-logic tests ----------------------------

#: quiet vehicle-level inputs: nothing pressed, nothing active, clutch open
QUIET = {
    "brake_pedal": 0.0,
    "accelerator_pedal": 0.0,
    "brake_switch": 0.0,
    "abs_active": 0.0,
    "retarder_active": 0.0,
    "exhaust_brake_active": 0.0,
    "clutch_open": 1.0,
    "road_slope": 0.0,
    "wheel_torque": 0.0,
    "torque_loss": 0.0,
}

#: small, hand-computable parameters: h = 2 (the acceleration of sample k - 2 at
#: sample k), a 10-sample reference needing 5, rule 1 only, one wheel
SMALL = EstimatorParams(
    dt=0.01,
    stale_after_s=0.1,
    wheels=(WheelSpec("FL", 1, "left"),),
    derivative=DerivativeParams(h=2, use_timestamps=False),
    reference=ReferenceParams(window=10, min_samples=5, min_std=1e-3),
    weco=WecoParams(rules=(1,), side="both"),
    event=EventParams(),
    filter=FilterParams(initial_bar=0.4, kd=0.5, min_valid_observations=2, fault_after=3),
)

#: the standard event of :meth:`Rig.brake`: pressure 0.01 bar per sample from raw
#: sample e0 (0.01 at e0), speed falling from e0 + 10 on; with h = 2 the first
#: deviating acceleration is that of sample e0 + 8, whose pressure is 0.09 bar
DEV_OFFSET = 8
DEV_PRESSURE = 0.09
EVENT_LEN = 40


def small_params(**changes: object) -> EstimatorParams:
    """SMALL with sub-dataclass fields replaced: small_params(event={"speed_min_kmh": 5})."""
    out: dict[str, object] = {}
    for key, value in changes.items():
        if isinstance(value, dict):
            out[key] = dataclasses.replace(getattr(SMALL, key), **value)
        else:
            out[key] = value
    return dataclasses.replace(SMALL, **out)


class Rig:
    """An Estimator whose store is written by hand, one tick per :meth:`step`."""

    def __init__(self, params: EstimatorParams = SMALL, inputs: object = None) -> None:
        self.params = params
        self.est = Estimator(params, inputs)  # type: ignore[arg-type]
        self.store = self.est.store
        self.values = {n: QUIET.get(n, 0.0) for n in self.store.names}
        for w in params.wheels:
            self.values[str(InputName("speed", w.name))] = 50.0
        self.frozen: set[str] = set()  # inputs not refreshed (they go stale)
        self.k = 0
        self.events: list[EventResult] = []

    @property
    def wheel(self) -> WheelEstimator:
        return self.est.wheels[0]

    def t(self, k: int) -> float:
        return k * self.params.dt

    def step(self, temp: dict[str, float] | None = None, **values: float) -> list[EventResult]:
        """One tick. ``v``/``p`` set every wheel's speed/pressure; other keyword values
        persist; ``temp`` values apply to this tick only."""
        if "v" in values:
            v = values.pop("v")
            values.update({str(InputName("speed", w.name)): v for w in self.params.wheels})
        if "p" in values:
            p = values.pop("p")
            values.update({str(InputName("pressure", w.name)): p for w in self.params.wheels})
        self.values.update(values)
        now = dict(self.values, **(temp or {}))
        t = self.t(self.k)
        idx, values, times = self.store.index, self.store.values, self.store.times
        for name, value in now.items():
            if name not in self.frozen:
                values[idx[name]], times[idx[name]] = value, t
        out = self.est.tick(t)
        self.events.extend(out)
        self.k += 1
        return out

    def run(
        self, n: int, temp: dict[str, float] | None = None, **values: float
    ) -> list[EventResult]:
        out: list[EventResult] = []
        for _ in range(n):
            out += self.step(temp, **values)
        return out

    def brake(
        self,
        pre: int = 20,
        *,
        v0: float = 50.0,
        decel: float = 0.05,
        slow_from: int = 10,
        gate: dict[int, dict[str, float]] | None = None,
        after: int = 40,
    ) -> tuple[int, list[EventResult]]:
        """``pre`` steady samples, the standard event, ``after`` steady samples.

        ``slow_from``: the event sample where the speed starts to fall (the deviation
        is then that of sample e0 + slow_from - 2, at 0.01 * (slow_from - 1) bar).
        ``gate`` maps an event sample index (0 = e0) to values for that tick only.
        Returns e0 (the raw index of the first pressure sample) and the results."""
        out = self.run(pre, v=v0, p=0.0)
        e0 = self.k
        v = v0
        for i in range(EVENT_LEN):
            if i >= slow_from:
                v -= decel
            out += self.step((gate or {}).get(i), v=v, p=min(0.01 * (i + 1), 0.3))
        out += self.run(after, v=v, p=0.0)
        return e0, out


@pytest.fixture
def rig() -> Rig:
    return Rig()
