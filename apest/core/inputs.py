"""The estimator's inputs by name: a wheel's speed or pressure, or a vehicle-level input.

The signal store, the configuration and the CAN decoder key inputs by a plain string
(``speed_FL``, ``brake_pedal``) so that the 100 Hz tick indexes lists. What a name
means is decided here, once: :meth:`InputName.parse` reads a string and ``str()``
writes one, and nothing else builds or takes apart the ``speed_``/``pressure_``
prefixes. The inputs are a wheel speed and an application pressure per wheel and
the driver and vehicle signals that gate an event (thesis ch. 2.1's simplifications).

>>> InputName.parse("speed_FL"), str(InputName("pressure", "RR"))
(InputName(kind='speed', wheel='FL'), 'pressure_RR')
>>> InputName.parse("brake_pedal")
InputName(kind='brake_pedal', wheel=None)
>>> wheel_inputs("FL")
('speed_FL', 'pressure_FL')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

WheelKind = Literal["speed", "pressure"]

#: the per-wheel inputs, in the store's order for each wheel
WHEEL_KINDS: tuple[WheelKind, ...] = ("speed", "pressure")

#: vehicle-level inputs, in the order of docs/interface.md
VEHICLE_INPUTS: tuple[str, ...] = (
    "brake_pedal",
    "accelerator_pedal",
    "brake_switch",
    "abs_active",
    "retarder_active",
    "exhaust_brake_active",
    "clutch_open",
    "road_slope",
    "wheel_torque",
    "torque_loss",
)


@dataclass(frozen=True, slots=True)
class InputName:
    """An input: ``kind`` is ``speed``/``pressure`` with its ``wheel``, or a vehicle input."""

    kind: str
    wheel: str | None = None

    def __post_init__(self) -> None:
        if (self.kind in WHEEL_KINDS) != (self.wheel is not None):
            raise ValueError(f"{self.kind!r}: a wheel input needs a wheel, no other input has one")

    @classmethod
    def parse(cls, name: str) -> InputName:
        """The input a store name stands for: ``speed_W``/``pressure_W``, else vehicle-level."""
        kind, _, wheel = name.partition("_")
        if kind in WHEEL_KINDS and wheel:
            return cls(kind, wheel)
        return cls(name)

    def __str__(self) -> str:
        return self.kind if self.wheel is None else f"{self.kind}_{self.wheel}"

    @property
    def wheel_kind(self) -> WheelKind | None:
        """``speed`` or ``pressure`` for a wheel's input, None for a vehicle-level one."""
        for k in WHEEL_KINDS:
            if self.kind == k:
                return k
        return None


def wheel_inputs(wheel: str) -> tuple[str, ...]:
    """The store names of a wheel's inputs (speed, pressure)."""
    return tuple(str(InputName(k, wheel)) for k in WHEEL_KINDS)
