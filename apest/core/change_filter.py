"""The recursive filter of thesis ch. 8 that averages while the brake is steady and
tracks when it changes.

Ch. 8 updates the estimate continuously, p_est += kd (p_obs - p_est), because the
application pressure is not a constant of the truck: linings and adjusters wear, a
brake is repaired. A fixed gain, or the variance-aware filter's fixed process noise
(:class:`apest.core.recursive_filter.VarianceAwareFilter`), pays for that at every
event: the last few observations weigh as if the brake were always drifting, and a
steady brake's estimate ends further from the truth than the mean of its own
observations. This filter runs two scalar Kalman filters on the same observations,
each with the observation's own variance R (from the event fit):

* the *averaging* model A, a constant: no process noise, so its estimate is the
  precision-weighted mean of every observation since it (re)started, with variance
  1 / (1 / P0 + sum 1 / R_i);
* the *tracking* model T, a random walk of ``process_noise`` (bar, one sigma) per
  event: the variance-aware filter.

Which of the two describes the brake is decided by a sequential test on their
innovations. Each observation's log predictive density under each model,
l = -(log S + v^2 / S) / 2 with v its innovation and S = P + q + R its predicted
variance, feeds Page's CUSUM of the log-likelihood ratio (apest.core.cusum's
``LowerCusum`` with k = 0, fed the negated increment):

    steady:    g <- max(0, g + c(l_T - l_A)),   g > ``change_threshold``: a change;
    changing:  g <- max(0, g + c(l_A - l_T)),   g > ``steady_threshold``: steady again.

c clips one observation's evidence to +-:data:`MAX_EVIDENCE` nats: a single odd
observation (the event fit's errors have heavier tails than a Gaussian) is no change.
While steady the estimate is A's. When a change is detected, A restarts from T's
state and the estimate is T's. While the brake changes, a second CUSUM gathers the
evidence that A's new stretch is not steady either (l_T - l_A again, alarm at
``change_threshold``), and A restarts from T each time it alarms; when the brake
settles, A has averaged over its latest stretch and the first test hands the
estimate back to it. Outliers are gated as
in the variance-aware filter: an innovation beyond ``gate_sigma`` standard deviations
of the estimate's prediction is not applied, and three in a row mean the brake has
changed: both models relearn from the prior spread. The spread is sqrt(P) of the
model in force.

>>> f = ChangeAwareFilter(initial=0.4, initial_spread=0.1, process_noise=0.003)
>>> for p in (0.46, 0.44, 0.45, 0.47, 0.43):
...     _ = f.update(p, var=0.0004)
>>> w = [1 / 0.01] + [1 / 0.0004] * 5     # the prior, then five equal observations
>>> mean = (0.4 * w[0] + 0.0004 ** -1 * (0.46 + 0.44 + 0.45 + 0.47 + 0.43)) / sum(w)
>>> abs(f.estimate - mean) < 1e-12, f.changing
(True, False)
>>> for i in range(1, 21):               # then the brake drifts, 0.005 bar per event
...     _ = f.update(0.45 + 0.005 * i, var=0.0004)
>>> f.changing, round(f.estimate, 3)      # found at the 15th: it tracks
(True, 0.521)
"""

from __future__ import annotations

import math

from apest.core.cusum import LowerCusum
from apest.core.recursive_filter import checked_state

#: the most evidence (nats) one observation adds to either test
MAX_EVIDENCE = 1.0


class _Model:
    """One scalar Kalman filter of a random walk with process variance ``q`` per event."""

    __slots__ = ("estimate", "q", "var")

    def __init__(self, estimate: float, var: float, q: float) -> None:
        self.estimate, self.var, self.q = estimate, var, q

    def log_density(self, p_obs: float, r: float) -> float:
        """The log predictive density of ``p_obs`` (less the constant log sqrt(2 pi))."""
        s = self.var + self.q + r
        v = p_obs - self.estimate
        return -0.5 * (math.log(s) + v * v / s)

    def update(self, p_obs: float, r: float) -> None:
        prior = self.var + self.q
        gain = prior / (prior + r)
        self.estimate += gain * (p_obs - self.estimate)
        self.var = (1.0 - gain) * prior

    def take(self, other: _Model) -> None:
        """Restart from ``other``'s estimate and variance."""
        self.estimate, self.var = other.estimate, other.var


class ChangeAwareFilter:
    """Averages a steady brake's observations, tracks a changing one; see the module doc."""

    __slots__ = (
        "_average",
        "_outliers",
        "_stale",
        "_test",
        "_track",
        "change_threshold",
        "changing",
        "count",
        "gate_sigma",
        "initial",
        "initial_spread",
        "last_gated",
        "min_var",
        "steady_threshold",
    )

    def __init__(
        self,
        initial: float,
        initial_spread: float = 0.1,
        process_noise: float = 0.003,
        gate_sigma: float = 4.0,
        min_std: float = 0.005,
        change_threshold: float = 6.0,
        steady_threshold: float = 3.0,
    ) -> None:
        if not (change_threshold > 0.0 and steady_threshold > 0.0):
            raise ValueError(f"thresholds must be > 0, got {change_threshold}, {steady_threshold}")
        self.initial = initial
        self.initial_spread = initial_spread
        self.gate_sigma = gate_sigma
        self.min_var = min_std * min_std
        self.change_threshold = change_threshold
        self.steady_threshold = steady_threshold
        var0 = initial_spread * initial_spread
        self._average = _Model(initial, var0, 0.0)
        self._track = _Model(initial, var0, process_noise * process_noise)
        #: the CUSUM of the evidence for the other model than the one in force, and while
        #: changing, of the evidence that the averaging model's stretch is not steady
        self._test = LowerCusum(k=0.0, h=change_threshold)
        self._stale = LowerCusum(k=0.0, h=change_threshold)
        #: whether a change was detected and the tracking model is in force
        self.changing = False
        self.count = 0
        self._outliers = 0
        #: whether the latest observation was gated out as an outlier
        self.last_gated = False

    # -- read ---------------------------------------------------------------------------

    @property
    def _in_force(self) -> _Model:
        return self._track if self.changing else self._average

    @property
    def estimate(self) -> float:
        return self._in_force.estimate

    @property
    def spread(self) -> float:
        """One standard deviation of the estimate (bar)."""
        return math.sqrt(self._in_force.var)

    @property
    def evidence(self) -> float:
        """The test's statistic g (nats) for the model not in force."""
        return self._test.statistic

    # -- update -------------------------------------------------------------------------

    def update(self, p_obs: float, var: float | None = None) -> float:
        """Apply one observation of variance ``var`` (bar^2); return the estimate."""
        r = max(self.min_var if var is None or not math.isfinite(var) else var, self.min_var)
        model = self._in_force
        s = model.var + model.q + r
        innovation = p_obs - model.estimate
        if self.count >= 3 and innovation * innovation > self.gate_sigma**2 * s:
            self._outliers += 1
            self.last_gated = self._outliers < 3
            if self.last_gated:
                return self.estimate
            self._relearn(model.estimate)  # three in a row: the brake changed
        self._outliers = 0
        self.last_gated = False
        l_avg = self._average.log_density(p_obs, r)
        l_track = self._track.log_density(p_obs, r)
        self._average.update(p_obs, r)
        self._track.update(p_obs, r)
        self.count += 1
        change = max(-MAX_EVIDENCE, min(MAX_EVIDENCE, l_track - l_avg))
        if not self.changing:
            if self._test.update(-change):
                self._restart(changing=True)
        elif self._test.update(change):
            self._restart(changing=False)
        elif self._stale.update(-change):
            self._restart(changing=True)  # still changing: A averages from here on
        return self.estimate

    def _restart(self, *, changing: bool) -> None:
        """A test alarmed: switch to (or stay in) ``changing``, both tests afresh; when
        changing, the averaging model starts again from the tracking model's state."""
        if changing:
            self._average.take(self._track)
        self.changing = changing
        self._test = LowerCusum(
            k=0.0, h=self.steady_threshold if changing else self.change_threshold
        )
        self._stale = LowerCusum(k=0.0, h=self.change_threshold)

    def _relearn(self, estimate: float) -> None:
        var0 = self.initial_spread * self.initial_spread
        for m in (self._average, self._track):
            m.estimate, m.var = estimate, var0
        self._restart(changing=True)

    # -- persistence --------------------------------------------------------------------

    def state(self) -> dict[str, float]:
        """Everything needed to resume after a restart (``estimate``, ``count`` and
        ``var`` as the other filters have them, of the model in force)."""
        return {
            "estimate": self.estimate,
            "count": self.count,
            "var": self._in_force.var,
            "average_bar": self._average.estimate,
            "average_var": self._average.var,
            "track_bar": self._track.estimate,
            "track_var": self._track.var,
            "changing": int(self.changing),
            "evidence": self._test.statistic,
            "stale_evidence": self._stale.statistic,
        }

    def restore(self, state: dict[str, float]) -> None:
        """Resume from :meth:`state`; raise ValueError for values no filter could have.

        A state saved by another kind of filter (``estimate``, ``count`` and ``var``
        only) resumes both models from its estimate and variance, steady.
        """
        estimate, count, var = checked_state(state, var_may_be_zero=False)
        avg = _checked_model(state, "average", estimate, var)
        track = _checked_model(state, "track", estimate, var)
        changing = state.get("changing", 0)
        if changing not in (0, 1) or (isinstance(changing, float) and not changing.is_integer()):
            raise ValueError(f"changing {changing!r} is not 0 or 1")
        stats = []
        for key in ("evidence", "stale_evidence"):
            value = float(state.get(key, 0.0))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{key} {value!r} is not a CUSUM statistic")
            stats.append(value)
        self._track.estimate, self._track.var = track
        self.count = count
        self._outliers = 0
        self.last_gated = False
        self._restart(changing=bool(changing))
        self._average.estimate, self._average.var = avg  # as saved, not restarted
        self._test.statistic, self._stale.statistic = stats


def _checked_model(
    state: dict[str, float], name: str, estimate: float, var: float
) -> tuple[float, float]:
    """(estimate, var) of one saved model, or the filter's own when it is not saved."""
    est = float(state.get(f"{name}_bar", estimate))
    v = float(state.get(f"{name}_var", var))
    if not (math.isfinite(est) and 0.0 <= est <= 10.0):
        raise ValueError(f"{name}_bar {est!r} is not a pressure in 0..10 bar")
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}_var {v!r} is not a finite variance")
    return est, v
