"""Each wheel's lag from its pressure signal to its slip, learned over braking events (F8).

Between the chamber pressure the brake ECU reports and the wheel's deceleration
lie the pressure sensor's own lag and transport delay, the torque's build-up and
the wheel-speed sensor's filter. The thesis's point of deviation (ch. 7.3.3, ch. 9)
and a plain event fit both read the pressure at the moment the *slip* starts,
which is late by that lag: the observation is high by the application rate times
the lag, and a drive with fast and slow applications scatters it. The event fit
therefore takes each wheel's pressure as it was ``lag`` seconds before
(:func:`apest.core.onset_fit.lagged`) and, after every fit, probes the wheel's SS
with the lag shifted by ``-d``, 0 and ``+d`` (:class:`apest.core.onset_fit.WheelFit`'s
``probe``, in noise variances). This piece turns the probes into the lag:

* each event's SS is a parabola in the lag through the three probes, which is a
  log-likelihood ``SS / (2 sigma^2)`` with curvature ``c = h / 2`` and a minimum at
  ``lag - g / h`` (g, h its first and second differences), trusted to two probe
  steps from where it was probed, and divided by the fit's variance inflation (its
  residuals are not white);
* the events' parabolas add up (a wheel's lag is a property of its hardware),
  each weighed down by ``memory`` per later event so the lag can follow a repair,
  with a Gaussian prior of spread ``prior_s`` around no lag;
* the lag is the sum's minimum, clipped to ``+-max_s``. An event whose parabola is
  not convex says nothing and is skipped.

>>> est = LagEstimator(probe_s=0.02)
>>> est.update(0.0, (10.0, 6.0, 4.0))      # SS falls towards a longer lag
0.0159
>>> est.count
1
"""

from __future__ import annotations

import math


class LagEstimator:
    """One wheel's lag (s) from its pressure signal to its slip; ``update`` per fit."""

    __slots__ = (
        "_h",
        "_hu",
        "count",
        "dead_zone",
        "inflation",
        "max_s",
        "memory",
        "prior",
        "probe_s",
        "value",
    )

    def __init__(
        self,
        probe_s: float,
        max_s: float = 0.12,
        prior_s: float = 0.03,
        memory: float = 0.99,
        inflation: float = 2.0,
        dead_zone: float = 0.0,
    ) -> None:
        if not probe_s > 0.0:
            raise ValueError(f"probe_s must be > 0, got {probe_s}")
        self.probe_s = probe_s
        self.max_s = max_s
        self.prior = 1.0 / (prior_s * prior_s)  # the prior's curvature
        self.memory = memory
        self.inflation = inflation
        self.dead_zone = dead_zone
        self._h = 0.0  # the events' summed curvature
        self._hu = 0.0  # ... times their minima
        self.count = 0
        self.value = 0.0

    @property
    def applied(self) -> float:
        """The lag the fit takes: :attr:`value` less the dead zone towards 0."""
        v, z = self.value, self.dead_zone
        return 0.0 if abs(v) <= z else v - z if v > 0 else v + z

    @property
    def spread(self) -> float:
        """One standard deviation of the learned lag (s): the summed curvature with the
        prior's, as a Gaussian's precision."""
        return 1.0 / math.sqrt(self._h + self.prior)

    def update(self, lag: float, probe: tuple[float, ...]) -> float:
        """Take one fit's probes (SS in noise variances at ``lag - d``, ``lag``,
        ``lag + d``); return the lag the next fit should use."""
        if len(probe) != 3 or not all(math.isfinite(x) for x in probe):
            return self.value
        minus, mid, plus = probe
        d = self.probe_s
        h = (plus - 2.0 * mid + minus) / (d * d)
        if not h > 0.0:
            return self.value
        g = (plus - minus) / (2.0 * d)
        step = max(-2.0 * d, min(2.0 * d, -g / h))
        curvature = 0.5 * h / self.inflation
        self._h = self.memory * self._h + curvature
        self._hu = self.memory * self._hu + curvature * (lag + step)
        self.count += 1
        best = self._hu / (self._h + self.prior)
        self.value = round(max(-self.max_s, min(self.max_s, best)), 4)
        return self.value

    def state(self) -> dict[str, float]:
        """Everything needed to resume after a restart."""
        return {"lag_s": self.value, "lag_h": self._h, "lag_hu": self._hu, "lag_n": self.count}

    def restore(self, state: dict[str, float]) -> None:
        """Resume from :meth:`state` (absent keys: nothing learned yet); ValueError for
        values no estimator could have."""
        value = float(state.get("lag_s", 0.0))
        h = float(state.get("lag_h", 0.0))
        hu = float(state.get("lag_hu", 0.0))
        n = state.get("lag_n", 0)
        if not (math.isfinite(value) and abs(value) <= self.max_s + 1e-9):
            raise ValueError(f"lag_s {value!r} is not a lag within +-{self.max_s} s")
        if not (math.isfinite(h) and h >= 0.0 and math.isfinite(hu)):
            raise ValueError(f"lag_h {h!r} / lag_hu {hu!r} are not a lag's sums")
        if isinstance(n, bool) or not float(n).is_integer() or n < 0:
            raise ValueError(f"lag_n {n!r} is not a count")
        self.value, self._h, self._hu, self.count = value, h, hu, int(n)
