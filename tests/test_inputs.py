"""Input names (apest.core.inputs) and the APEST_Status input groups that use them."""

from __future__ import annotations

import pytest

from apest.core.inputs import VEHICLE_INPUTS, WHEEL_KINDS, InputName, wheel_inputs
from apest.engine import STATUS_GROUPS


@pytest.mark.parametrize("name", [*VEHICLE_INPUTS, *wheel_inputs("FL"), "speed_RL2"])
def test_parse_and_str_round_trip(name: str) -> None:
    assert str(InputName.parse(name)) == name


def test_parse_kinds() -> None:
    assert InputName.parse("pressure_RR") == InputName("pressure", "RR")
    assert InputName.parse("pressure_RR").wheel_kind == "pressure"
    assert InputName.parse("brake_pedal") == InputName("brake_pedal")
    assert InputName.parse("brake_pedal").wheel_kind is None
    assert InputName.parse("speed_") == InputName("speed_")  # no wheel: not a wheel input


def test_a_wheel_kind_needs_a_wheel() -> None:
    with pytest.raises(ValueError, match="needs a wheel"):
        InputName("speed")
    with pytest.raises(ValueError, match="needs a wheel"):
        InputName("brake_pedal", "FL")


def test_status_groups_cover_every_input_once() -> None:
    kinds = [k for _, group in STATUS_GROUPS for k in group]
    assert sorted(kinds) == sorted([*WHEEL_KINDS, *VEHICLE_INPUTS])
    assert [bit for bit, _ in STATUS_GROUPS] == [1, 2, 4, 8]
