"""The brake's torque from its chamber pressure: a smooth knee and a build-up lag.

Thesis ch. 3.2, eq. 1-8: the diaphragm's force ``p A_d`` must overcome the return
spring ``k x`` and the damper ``c x'`` of the push rod before the pads press on the
disc, and the diaphragm's area ``A_d`` changes with the push rod's travel. Linearised
(eq. 8 with the rod at its stop) that is a hinge, ``F = k_b max(0, p - p_a)``. This
module keeps the two effects the linearisation drops:

* **A smooth knee.** The area change and the pads bedding in round the hinge over a
  width ``w`` (bar), symmetrically about ``p_a``, so that far above the knee the
  force is the hinge's line ``k_b (p - p_a)``. The application pressure ``p_a`` is
  therefore *the intercept of the force's linear asymptote*: the simulator's truth.
  Two shapes:

  - ``quadratic``: 0 below ``p_a - w/2``, ``k_b (p - p_a + w/2)^2 / (2 w)`` within
    the knee, ``k_b (p - p_a)`` above ``p_a + w/2`` (continuous in value and slope);
  - ``softplus``: ``k_b s ln(1 + exp((p - p_a) / s))`` with ``s = w / (8 ln 2)``,
    the same force at ``p_a`` as the quadratic (``k_b w / 8``); it never quite
    reaches 0, but below ``p_a - w`` it is under ``k_b w 10^-3``.

* **A build-up lag.** The damper, the lever's and the calliper's compliance make the
  torque follow its static value with a first-order lag ``tau``
  (:class:`TorqueLag`, the exact discretisation for a value held over the step).

>>> [round(knee_force(p, 0.40, 6000.0, 0.08), 3) for p in (0.35, 0.40, 0.44, 1.40)]
[0.0, 60.0, 240.0, 6000.0]
>>> round(asymptote_intercept([1.0, 2.0], [knee_force(p, 0.4, 6000.0, 0.08) for p in (1, 2)]), 6)
0.4
>>> lag = TorqueLag(tau_s=0.05, dt=0.01)
>>> [round(lag.update(1000.0), 1) for _ in range(3)]
[181.3, 329.7, 451.2]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

SHAPES = ("quadratic", "softplus")
_LN2 = math.log(2.0)


def knee_force(
    pressure_bar: float,
    application_bar: float,
    gain_n_per_bar: float,
    width_bar: float,
    shape: str = "quadratic",
) -> float:
    """Static brake force (N) of a knee of ``width_bar`` centred on ``application_bar``."""
    x = pressure_bar - application_bar
    if width_bar <= 0.0:
        return gain_n_per_bar * x if x > 0.0 else 0.0
    if shape == "softplus":
        s = width_bar / (8.0 * _LN2)
        z = x / s
        if abs(z) > 40.0:  # within e^-40 of the hinge (and no overflow for a tiny width)
            return gain_n_per_bar * x if x > 0.0 else 0.0
        soft = z + math.log1p(math.exp(-z)) if z > 0.0 else math.log1p(math.exp(z))
        return gain_n_per_bar * s * soft
    half = 0.5 * width_bar
    if x <= -half:
        return 0.0
    if x >= half:
        return gain_n_per_bar * x
    return gain_n_per_bar * (x + half) * (x + half) / (2.0 * width_bar)


def asymptote_intercept(pressures_bar: Sequence[float], forces_n: Sequence[float]) -> float:
    """The pressure where the least-squares line through (pressure, force) crosses zero.

    Given points well above the knee, this is the application pressure of the truth.
    """
    n = len(pressures_bar)
    if n < 2 or n != len(forces_n):
        raise ValueError("asymptote_intercept: need two or more (pressure, force) pairs")
    mp = math.fsum(pressures_bar) / n
    mf = math.fsum(forces_n) / n
    sxx = math.fsum((p - mp) * (p - mp) for p in pressures_bar)
    sxy = math.fsum((p - mp) * (f - mf) for p, f in zip(pressures_bar, forces_n, strict=True))
    if sxx <= 0.0 or sxy == 0.0:
        raise ValueError("asymptote_intercept: the points do not define a sloped line")
    slope = sxy / sxx
    return mp - mf / slope


@dataclass
class TorqueLag:
    """First-order lag of the brake force behind its static value; ``update`` once per step."""

    tau_s: float
    dt: float
    value: float = 0.0

    def __post_init__(self) -> None:
        self._alpha = 1.0 - math.exp(-self.dt / self.tau_s) if self.tau_s > 0.0 else 1.0

    def update(self, static_n: float) -> float:
        """Advance one step towards ``static_n``; return the force now (N)."""
        self.value += (static_n - self.value) * self._alpha
        return self.value
