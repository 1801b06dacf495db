"""Acceleration from wheel speed by the symmetric difference (thesis ch. 6.2, eq. 36).

eq. 36 is f'(x) = (f(x + h) - f(x - h)) / 2h with h = 50 samples. Made causal:
at sample k it gives the acceleration *of sample k - h*,

    a[k - h] = (v[k] - v[k - 2h]) / (2 h dt),

so the output lags the input by h samples; :class:`apest.core.delay.DelayLine`
delays the pressure by the same h to keep both in phase (ch. 6.4).

Speeds come in km/h (the frame's unit); acceleration goes out in m/s^2. With
``use_timestamps`` the divisor is the real time between the two speed samples
(equal to 2 h dt when sampling is regular).

>>> d = SymmetricDifference(h=2, dt=0.01)
>>> out = [d.update(3.6 * k * 0.01, k * 0.01) for k in range(6)]  # v = (1 m/s^2) t
>>> [None if a is None else round(a, 9) for a in out]
[None, None, None, None, 1.0, 1.0]

:meth:`SymmetricDifference.update_many` is the same for a block of samples, bit for bit:

>>> d2 = SymmetricDifference(h=2, dt=0.01)
>>> k = np.arange(6)
>>> d2.update_many(3.6 * k * 0.01, k * 0.01).round(9).tolist()
[nan, nan, nan, nan, 1.0, 1.0]
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class SymmetricDifference:
    """Causal eq. 36 over a ring buffer of 2h + 1 speed samples."""

    __slots__ = ("_i", "_n", "_scale", "_t", "_use_t", "_v", "h", "value")

    def __init__(self, h: int = 50, dt: float = 0.01, *, use_timestamps: bool = False) -> None:
        if h < 1:
            raise ValueError(f"h must be >= 1, got {h}")
        self.h = h
        self._n = 2 * h + 1
        self._v = [0.0] * self._n
        self._t = [0.0] * self._n
        self._i = 0  # samples seen
        self._use_t = use_timestamps
        self._scale = 1.0 / (3.6 * 2 * h * dt)
        #: the latest acceleration (m/s^2) of sample k - h, or None while filling
        self.value: float | None = None

    @property
    def settled(self) -> bool:
        """Whether the window is full (the same surface as the observer's)."""
        return self.value is not None

    def reset(self) -> None:
        """Forget the history (after a gap: the difference would span it)."""
        self._i = 0
        self.value = None

    def update(self, v_kmh: float, t: float) -> float | None:
        """Add the speed of sample k; return the acceleration of sample k - h."""
        n = self._n
        slot = self._i % n
        self._v[slot] = v_kmh
        self._t[slot] = t
        self._i += 1
        if self._i < n:
            return None
        old = self._i % n  # the slot of sample k - 2h (next to be overwritten)
        if self._use_t:
            span = t - self._t[old]
            acc = (v_kmh - self._v[old]) / (3.6 * span) if span > 0.0 else 0.0
        else:
            acc = (v_kmh - self._v[old]) * self._scale
        self.value = acc
        return acc

    def update_many(self, v_kmh: FloatArray, t: FloatArray) -> FloatArray:
        """:meth:`update` for each sample in turn, as one array (NaN for None), bit for bit."""
        m, n, h2 = len(v_kmh), self._n, 2 * self.h
        i0 = self._i
        keep = min(i0, n)
        held = [(i0 - keep + j) % n for j in range(keep)]  # slots of the held samples, oldest first
        ext_v = np.concatenate([np.array([self._v[s] for s in held]), v_kmh])
        ext_t = np.concatenate([np.array([self._t[s] for s in held]), t])
        acc = np.full(m, np.nan)
        first = max(0, h2 - i0)  # the first new sample with 2h before it
        if first < m:
            j = np.arange(keep + first, keep + m)
            dv = ext_v[j] - ext_v[j - h2]
            if self._use_t:
                span = ext_t[j] - ext_t[j - h2]
                with np.errstate(divide="ignore", invalid="ignore"):
                    acc[first:] = np.where(span > 0.0, dv / (3.6 * span), 0.0)
            else:
                acc[first:] = dv * self._scale
        self._i = i_end = i0 + m
        last = min(i_end, n)
        if m:
            slots = np.arange(i_end - last, i_end) % n
            buf_v, buf_t = np.array(self._v), np.array(self._t)
            buf_v[slots] = ext_v[len(ext_v) - last :]
            buf_t[slots] = ext_t[len(ext_t) - last :]
            self._v, self._t = buf_v.tolist(), buf_t.tolist()
            if i_end >= n:
                self.value = float(acc[-1])
        return acc
