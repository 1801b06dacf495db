"""One-sided lower CUSUM on standardised deviations (thesis ch. 5: "CUSUM ... not used").

Ch. 5 names CUSUM beside the WECO rules (ch. 5.2) as a change detector it left
unexplored. A brake only slows the wheel, so only a drop of the mean matters.
On z = (x - mean) / std from the pre-braking reference (as for the WECO rules),
Page's lower CUSUM with allowance (drift) k and threshold h is

    S_0 = 0,   S_n = max(0, S_{n-1} - z_n - k),   alarm at the first n with S_n > h.

It is the repeated sequential probability ratio test of a mean 0 against a mean
-2k: k is half the smallest drop (in sigmas) worth detecting fast. The change time
estimate is the sample after the last n with S_n = 0 (the maximum-likelihood
change point for a step of that size): every sample from there on pushed S up.
It precedes the alarm, so it is the sample to read the pressure at.

Calibration (Siegmund's corrected diffusion approximation, for iid N(mu, 1)
increments of a CUSUM ``S_n = max(0, S_{n-1} + X_n)``):

    ARL(h) = (exp(-2 mu b) + 2 mu b - 1) / (2 mu^2),   b = h + 1.166,
    (b^2 when mu = 0).

In control (z ~ N(0, 1)) the increments -z - k have mu = -k, so

    ARL0(h, k) = (exp(2 k b) - 2 k b - 1) / (2 k^2);

:func:`threshold_for_arl` inverts it by bisection for a requested ARL0 (samples to
a false alarm); :func:`arl` with ``shift`` gives the mean delay of detecting a
drop of ``shift`` sigmas.

Correlated samples. The h = 50 difference is a 1 s moving window: when the
acceleration fluctuations (road, driveline) dominate, neighbouring values share
almost all their samples and the partial sums of z grow like a random walk with a
*long-run* variance ``variance_factor`` = 1 + 2 sum_m rho(m) times the marginal
one (2h = 100 for white acceleration noise seen through the window; about 0 for
white speed noise, whose differences telescope). The iid formula then overstates
ARL0 by orders of magnitude (measured: 26 samples instead of 500 for a 100-sample
window). Rather than decimating to independent samples (which would quantise the
change time to 2h samples = 1 s), the detector stays at the full rate and the
calibration is corrected with that one number, tau^2 = variance_factor:

- the diffusion limit of the CUSUM sum has drift -k and variance tau^2 per sample,
  which is that of an iid CUSUM with k / tau and h / tau;
- the overshoot is not that of iid steps: a smooth sequence lingers at the
  reflecting zero and at the top for about one correlation length, which acts as
  an extra barrier; measured on moving averages of length w (variance factor w),
  it is 1.2 to 1.5 w in units of z, and 1.166 tau^2 is used (exact at w = 1),

so b = h / tau + 1.166 tau in the formula above. Simulated on moving averages of
2 to 200 samples with k = 0.25 to 1 (tests/test_cusum.py checks two), the measured
ARL0 is within a factor 0.7 to 1.5 of the target whenever ``arl0`` >= 50
``variance_factor``; shorter targets come out too short. Factors below 1 are
treated as 1. Measure the factor on pre-braking z with :func:`variance_factor`,
which takes the worst time scale rather than the long-run limit: the outputs of
a differentiator (eq. 36, the observer) have a long-run variance near 0 for white
speed noise, yet positive correlation over tens of samples, which is the scale
CUSUM excursions live on.

>>> c = LowerCusum(k=0.5, h=2.0)
>>> [c.update(z) for z in (0.2, -1.0, -1.5, 0.5, -2.0, -0.7)]
[False, False, False, False, False, True]
>>> round(c.statistic, 9), c.alarm_index, c.change_index
(2.2, 5, 1)
>>> round(threshold_for_arl(1000.0, 0.5), 3)
5.063
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Siegmund's overshoot correction for N(., 1) steps: -2 zeta(1/2) / sqrt(2 pi)
OVERSHOOT = 1.166


def arl(h: float, k: float, shift: float = 0.0, variance_factor: float = 1.0) -> float:
    """Siegmund's average run length (samples) of the lower CUSUM.

    ``shift`` is the mean of z (0 in control, negative for a drop of that many
    sigmas); ``variance_factor`` the long-run variance of z over its marginal one.
    """
    if h < 0.0 or variance_factor <= 0.0:
        raise ValueError(f"need h >= 0 and variance_factor > 0, got {h}, {variance_factor}")
    tau = math.sqrt(max(variance_factor, 1.0))
    mu = (-shift - k) / tau
    b = h / tau + OVERSHOOT * tau
    if abs(mu) < 1e-9:
        return b * b
    x = 2.0 * mu * b
    if -x > 700.0:
        return math.inf
    return (math.expm1(-x) + x) / (2.0 * mu * mu)  # expm1: exact as mu -> 0


def threshold_for_arl(arl0: float, k: float, variance_factor: float = 1.0) -> float:
    """The threshold h whose in-control ARL (Siegmund) is ``arl0`` samples; 0 if below."""
    if arl0 <= 1.0:
        raise ValueError(f"arl0 must be > 1 sample, got {arl0}")
    if k < 0.0:
        raise ValueError(f"k must be >= 0, got {k}")
    if arl(0.0, k, 0.0, variance_factor) >= arl0:
        return 0.0
    lo, hi = 0.0, 1.0
    while arl(hi, k, 0.0, variance_factor) < arl0:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if arl(mid, k, 0.0, variance_factor) < arl0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def variance_factor(z: Sequence[float], max_lag: int) -> float:
    """Variance growth of partial sums of z over the iid rate, on the worst scale <= max_lag.

    For each L <= ``max_lag`` the Bartlett estimate 1 + 2 sum_{m <= L} (1 - m / (L + 1))
    rho(m) is about Var(z_1 + ... + z_{L+1}) / ((L + 1) Var z); the largest one is
    returned (so >= 1). For positive correlation it grows to the long-run factor
    1 + 2 sum rho(m) (take ``max_lag`` a few correlation lengths: 2h and more for
    the eq. 36 difference); for a differentiated signal whose long-run variance
    vanishes (white speed noise through any differentiator) it is the peak at the
    short scales a CUSUM excursion actually lives on, not the long-run ~0, which
    would make the threshold far too low. O(n max_lag): for calibration on a
    pre-braking record, not for the per-sample path.
    """
    n = len(z)
    if n < 2 or not 0 <= max_lag < n:
        raise ValueError(f"need 2 <= len(z) and 0 <= max_lag < len(z), got {n}, {max_lag}")
    m = math.fsum(z) / n
    d = [x - m for x in z]
    c0 = math.fsum(x * x for x in d) / n
    if c0 <= 0.0:
        raise ValueError("z has no variance")
    s1 = s2 = 0.0  # sum rho(m), sum m rho(m)
    best = 1.0
    for lag in range(1, max_lag + 1):
        rho = math.fsum(d[i] * d[i + lag] for i in range(n - lag)) / (n * c0)
        s1 += rho
        s2 += lag * rho
        best = max(best, 1.0 + 2.0 * (s1 - s2 / (lag + 1)))
    return best


class LowerCusum:
    """Page's lower CUSUM; ``update(z)`` returns whether it has alarmed (latched)."""

    __slots__ = (
        "_last_zero",
        "_n",
        "alarm_index",
        "arl0",
        "change_index",
        "h",
        "k",
        "statistic",
        "variance_factor",
    )

    def __init__(
        self,
        k: float = 0.5,
        h: float | None = None,
        *,
        arl0: float | None = None,
        variance_factor: float = 1.0,
    ) -> None:
        """Give ``h`` directly, or ``arl0`` (samples, default 10 000) to calibrate it."""
        if k < 0.0:
            raise ValueError(f"k must be >= 0, got {k}")
        if variance_factor <= 0.0:
            raise ValueError(f"variance_factor must be > 0, got {variance_factor}")
        if h is not None and arl0 is not None:
            raise ValueError("give h or arl0, not both")
        self.k = k
        self.variance_factor = variance_factor
        if h is None:
            target = 10_000.0 if arl0 is None else arl0
            h = threshold_for_arl(target, k, variance_factor)
        elif h < 0.0:
            raise ValueError(f"h must be >= 0, got {h}")
        self.h = h
        #: in-control ARL (samples) of (h, k) by Siegmund's approximation
        self.arl0 = arl(h, k, 0.0, variance_factor)
        self.reset()

    def reset(self) -> None:
        """Start over (at the start of each braking event)."""
        self._n = 0
        self._last_zero = -1  # S is 0 before the first sample
        #: the CUSUM S_n of the latest sample (>= 0, in sigmas)
        self.statistic = 0.0
        #: index (from 0 since reset) of the first sample with S > h, or None
        self.alarm_index: int | None = None
        #: estimated first changed sample: one after the last S = 0 before the alarm
        self.change_index: int | None = None

    def update(self, z: float) -> bool:
        """Add one standardised deviation; True from the alarm on until :meth:`reset`."""
        n = self._n
        self._n = n + 1
        s = self.statistic - z - self.k
        if s <= 0.0:
            s = 0.0
            self._last_zero = n
        self.statistic = s
        if self.alarm_index is None:
            if s <= self.h:
                return False
            self.alarm_index = n
            self.change_index = self._last_zero + 1
        return True
