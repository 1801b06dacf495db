"""A wheel's brake-pressure sensor as the ECU reads it: lag, delay, gain, offset, steps.

The thesis's pressure signal was the ECU's, filtered and truncated (ch. 2.1, 6.3-6.5);
it had "no phase shift" to the wheel speeds only by assumption (ch. 6.4). A real
sensor and its wiring add, in this order:

1. a **transport delay** ``d`` (the line from the chamber to the sensor, the ECU's
   sampling), a fractional shift of the trace by linear interpolation;
2. a **first-order lag** ``tau`` (the sensor's own bandwidth);
3. a **gain error** ``g`` (a few %) and an **offset** ``o`` (hundredths of a bar):
   ``(1 + g) p + o``;
4. white **noise** of ``noise_bar``;
5. the ECU's **zero clamp**: readings below ``zero_below_bar`` (and all negative
   ones) are sent as 0;
6. **quantisation** to the scenario's step: ``floor`` truncation as in ch. 6.5
   (:func:`apest.sim.measurement.truncate_pressure_raw`), or ``round`` to the
   nearest step.

The truth's application pressure is in the sensor's own scale, ``(1 + g) p_a + o``
(:meth:`PressureSensor.static`): that is the reading at which the brake bites in
steady state, and the scale in which the ECU uses the estimate; the gain and offset
cannot be seen on the bus. The delay and lag are dynamics, not part of it.

>>> import numpy as np
>>> s = PressureSensor(gain_error=0.02, offset_bar=-0.01)
>>> round(s.static(0.5), 4)
0.5
>>> p = np.array([[0.0, 0.0, 1.0, 1.0, 1.0]])
>>> read(p, (PressureSensor(delay_s=0.01),), 0.01, np.random.default_rng(0)).tolist()
[[0.0, 0.0, 0.0, 1.0, 1.0]]
>>> quantize_raw(np.array([0.4372, 0.4449]), 0.01, "round").tolist()
[440, 440]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.sim.measurement import MAX_U16, first_order_rows, truncate_pressure_raw

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

QUANTIZERS = ("floor", "round")


@dataclass(frozen=True)
class PressureSensor:
    """One wheel's sensor; the defaults are a perfect one."""

    lag_s: float = 0.0
    delay_s: float = 0.0
    gain_error: float = 0.0
    offset_bar: float = 0.0
    noise_bar: float = 0.0
    zero_below_bar: float = 0.0

    def static(self, pressure_bar: float) -> float:
        """The steady-state reading of a true ``pressure_bar`` (no delay, lag, noise, step)."""
        return (1.0 + self.gain_error) * pressure_bar + self.offset_bar


def delayed(x: FloatArray, delay_samples: float) -> FloatArray:
    """``x`` shifted later by a fractional number of samples (before the start: ``x[0]``)."""
    if delay_samples <= 0.0:
        return x.copy()
    k = np.arange(x.size, dtype=np.float64)
    out: FloatArray = np.interp(k - delay_samples, k, x)
    return out


def read(
    pressure_bar: FloatArray,
    sensors: Sequence[PressureSensor],
    dt: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Each wheel's reading (bar, before quantisation); one sensor per row of ``pressure_bar``."""
    rows = [delayed(pressure_bar[i], s.delay_s / dt) for i, s in enumerate(sensors)]
    lagged = first_order_rows(np.stack(rows), [s.lag_s for s in sensors], dt)
    out = np.empty_like(lagged)
    for i, s in enumerate(sensors):
        y = (1.0 + s.gain_error) * lagged[i] + s.offset_bar
        if s.noise_bar > 0.0:
            y = y + rng.normal(0.0, s.noise_bar, size=y.shape)
        out[i] = np.where(y < s.zero_below_bar, 0.0, np.maximum(y, 0.0))
    return out


def quantize_raw(reading_bar: FloatArray, step_bar: float, quantizer: str = "floor") -> IntArray:
    """The frame's raw millibar: floor-truncated (ch. 6.5) or rounded to ``step_bar``."""
    if quantizer == "floor":
        return truncate_pressure_raw(reading_bar, step_bar)
    if quantizer != "round":
        raise ValueError(f"quantizer {quantizer!r}: expected one of {', '.join(QUANTIZERS)}")
    step_mbar = round(step_bar * 1000.0)
    steps = np.rint(np.maximum(reading_bar, 0.0) * 1000.0 / step_mbar)
    return np.minimum(steps.astype(np.int64) * step_mbar, MAX_U16)
