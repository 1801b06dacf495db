"""What the brake ECU puts on the bus: noise, resolution and truncation.

- wheel speeds: white noise of a few hundredths of km/h, then the frame's 1/256 km/h;
- chamber pressure: floor-truncated to the ECU's step (thesis ch. 6.5, Figure 13),
  default 0.05 bar, carried in the frame's 0.001 bar units;
- torque: noise, then the frame's 2 Nm.

All functions return raw integer frame values; they never see the physics.

>>> import numpy as np
>>> truncate_pressure_raw(np.array([0.0, 0.149999, 0.15, 0.4372]), 0.05).tolist()
[0, 100, 150, 400]
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: largest valid raw value of an unsigned 16-bit J1939 signal (0xFB00 and up mean "no value")
MAX_U16 = 0xFAFF
MAX_U8 = 0xFA


def truncate_pressure_raw(pressure_bar: FloatArray, step_bar: float) -> IntArray:
    """Floor-truncate to ``step_bar`` and express in the frame's millibar (exact integers).

    The tiny tolerance keeps values that are a whole number of steps in binary
    floating point (0.15 / 0.05 = 2.9999999999999996) on their own step.
    """
    step_mbar = round(step_bar * 1000.0)
    steps = np.floor(np.maximum(pressure_bar, 0.0) * 1000.0 / step_mbar + 1e-9)
    return np.minimum(steps.astype(np.int64) * step_mbar, MAX_U16)


def wheel_speed_raw(
    speed_mps: FloatArray,
    noise_kmh: float,
    rng: np.random.Generator,
    *,
    filter_s: float = 0.0,
    dt: float = 0.01,
) -> IntArray:
    """Noisy wheel speed in the frame's 1/256 km/h units (samples on the last axis).

    With ``filter_s`` > 0 the ECU smooths the noisy speed with a first-order low-pass
    of that time constant before sending it (the thesis's signals "were subjected to
    some filtering", ch. 2.1): a lag between wheel speed and pressure.
    """
    kmh = speed_mps * 3.6 + rng.normal(0.0, noise_kmh, size=speed_mps.shape)
    if filter_s > 0.0:
        kmh = first_order_lowpass(kmh, filter_s, dt)
    return np.clip(np.rint(kmh * 256.0), 0, MAX_U16).astype(np.int64)


def scaled_raw(value: FloatArray, scale: float, low: int, high: int) -> IntArray:
    """Round ``value / scale`` to the nearest raw step and clip to ``[low, high]``."""
    return np.clip(np.rint(value / scale), low, high).astype(np.int64)


def first_order_lowpass(x: FloatArray, tau_s: float, dt: float) -> FloatArray:
    """``y[k] = y[k-1] + (1 - exp(-dt/tau)) (x[k] - y[k-1])`` along the last axis, y[0] = x[0]."""
    alpha = 1.0 - math.exp(-dt / tau_s)
    y = np.empty_like(x)
    acc = x[..., 0].copy()
    y[..., 0] = acc
    for k in range(1, x.shape[-1]):
        acc += alpha * (x[..., k] - acc)
        y[..., k] = acc
    return y


def first_order_rows(x: FloatArray, tau_s: Sequence[float], dt: float) -> FloatArray:
    """:func:`first_order_lowpass` with each row's own time constant (0 = that row as it is).

    Plain Python floats, one row at a time: 0.13 s for four rows of 20 minutes at 100 Hz,
    against 0.46 s stepping the four as one array like :func:`first_order_lowpass`.
    """
    y = np.array(x, dtype=np.float64, copy=True)
    for i, tau in enumerate(tau_s):
        if tau <= 0.0 or y.shape[-1] == 0:
            continue
        alpha = 1.0 - math.exp(-dt / tau)
        row = y[i].tolist()
        acc = row[0]
        for k in range(1, len(row)):
            acc += alpha * (row[k] - acc)
            row[k] = acc
        y[i] = row
    return y
