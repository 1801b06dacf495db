"""Each wheel's speed: body speed, tyre slip, rolling radius and turning.

A wheel's circumferential speed differs from the body's by the longitudinal slip,
which for small slip is the wheel's own longitudinal force over its slip stiffness
times its normal load (the linear brush model). The ECU converts the wheel's angular
speed with a nominal radius, so a tyre that is 0.5 % larger reads 0.5 % slow. In a
turn the outer wheels travel further (thesis ch. 2.1.3): at curvature ``kappa`` the
left side moves at ``v (1 - kappa b/2)`` and the right at ``v (1 + kappa b/2)`` for a
track width ``b`` (left turns positive). The wheels are thus coupled through the body
speed, yet a braked wheel carries its own slip signature.

All functions are vectorised over samples (last axis) and wheels (first axis: FL, FR,
RL, RR).

>>> import numpy as np
>>> v = np.array([20.0])
>>> n = normal_loads(24000.0, np.array([0.0]), np.array([0.0]), 0.4, 1.3, 4.2)
>>> [round(float(x)) for x in n[:, 0]]
[47088, 47088, 70632, 70632]
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from apest.sim.vehicle import G

FloatArray = npt.NDArray[np.float64]

#: sign of each wheel's lateral offset: left wheels -1, right wheels +1
SIDE = np.array([-1.0, 1.0, -1.0, 1.0])
MAX_SLIP = 0.3


def normal_loads(
    mass_kg: float | FloatArray,
    grade_pct: FloatArray,
    accel: FloatArray,
    front_share: float | FloatArray,
    cg_height_m: float,
    wheelbase_m: float,
) -> FloatArray:
    """Normal load per wheel (N), with the longitudinal load transfer ``m a h / L``.

    ``mass_kg`` and ``front_share`` may be arrays over the samples (a load change).
    """
    cos_a = 1.0 / np.sqrt(1.0 + (grade_pct / 100.0) ** 2)
    weight = mass_kg * G * cos_a
    transfer = mass_kg * accel * cg_height_m / wheelbase_m
    front = 0.5 * (weight * front_share - transfer)
    rear = 0.5 * (weight * (1.0 - front_share) + transfer)
    return np.stack([front, front, rear, rear])


def slip(force_n: FloatArray, normal_n: FloatArray, stiffness: FloatArray) -> FloatArray:
    """Longitudinal slip, positive when driving: ``F_x / (C_x F_z)``, clipped at +-30 %."""
    s = force_n / (stiffness[:, None] * np.maximum(normal_n, 1.0))
    return np.clip(s, -MAX_SLIP, MAX_SLIP)


def wheel_speeds(
    body_speed: FloatArray,
    slip_ratio: FloatArray,
    radius_error: FloatArray,
    curvature: FloatArray,
    track_m: float,
) -> FloatArray:
    """Speed each wheel reports (m/s) before measurement noise."""
    turn = 1.0 + SIDE[:, None] * curvature[None, :] * (0.5 * track_m)
    radius = 1.0 / (1.0 + radius_error[:, None])
    speeds: FloatArray = np.maximum(0.0, body_speed[None, :] * (1.0 + slip_ratio) * turn * radius)
    return speeds
