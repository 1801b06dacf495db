"""A stop during which the truck is loaded or unloaded: mass, axle shares and tyre radii.

Thesis ch. 2.1: the test truck "carried weights on it to simulate real transporting
scenarios"; in service the load changes at every stop. What changes, and how an
estimator sees it:

* the **mass** (eq. 22-30): the same brake force decelerates the truck less or more,
  and rolling resistance and slope forces scale with it;
* the **axle load shares**: the normal load on each wheel, and so each tyre's slip
  under the same force (``apest.sim.tyres``);
* each tyre's **loaded rolling radius**: a tyre under more load is compressed and rolls
  on a smaller radius, so its wheel speed reads higher: the relative radius changes by
  ``c`` per tonne more on that wheel (``c`` about -0.1 to -0.2 % per tonne).

The brakes themselves do not change: the application pressures stay.

>>> before = Load(mass_kg=20000.0, front_share=0.4, radius_error=(0.0, 0.0, 0.0, 0.0))
>>> after = after_change(before, 8000.0, -0.05, (-0.002,) * 4)
>>> after.mass_kg, round(after.front_share, 2)
(28000.0, 0.35)
>>> [round(x, 5) for x in after.radius_error]      # 0.9 t more in front, 3.1 t at the rear
[-0.0018, -0.0018, -0.0062, -0.0062]
"""

from __future__ import annotations

from dataclasses import dataclass

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class LoadPlan:
    """One truck's stop: when, how long, and what changes (drawn from ``[load_change]``)."""

    at_s: float
    stand_s: float
    delta_kg: float
    share_change: float
    radius_per_tonne: Quad
    stop_depth_bar: float


@dataclass(frozen=True)
class Load:
    """What the load sets: mass, the front axle's share of it, each tyre's radius error."""

    mass_kg: float
    front_share: float
    radius_error: Quad


def wheel_loads_t(mass_kg: float, front_share: float) -> Quad:
    """Static load on each wheel (FL, FR, RL, RR), tonnes."""
    front = 0.5 * mass_kg * front_share / 1000.0
    rear = 0.5 * mass_kg * (1.0 - front_share) / 1000.0
    return (front, front, rear, rear)


def after_change(
    before: Load, delta_kg: float, share_change: float, radius_per_tonne: Quad
) -> Load:
    """The load after ``delta_kg`` more (less if negative) and a front share ``share_change``."""
    mass = before.mass_kg + delta_kg
    share = min(0.7, max(0.2, before.front_share + share_change))
    w0 = wheel_loads_t(before.mass_kg, before.front_share)
    w1 = wheel_loads_t(mass, share)
    e = [
        (1.0 + before.radius_error[i]) * (1.0 + radius_per_tonne[i] * (w1[i] - w0[i])) - 1.0
        for i in range(4)
    ]
    return Load(mass, share, (e[0], e[1], e[2], e[3]))
