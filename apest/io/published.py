"""apest's published frames read back: APEST_Estimate* and APEST_Status, decoded through
the output layout (dbc/apest.dbc at the configured priority and source address).

The inverse of :class:`~apest.io.codec.OutputEncoder`, for ``apest watch`` (a
technician's live view of a running vehicle) and anything else that reads apest's
frames off a bus. A frame matches by its PGN and source address whatever its
priority; ``LastObservedPressure``'s "not available" code reads as None, the state
by its name, and the status's input masks as the names of their groups
(docs/interface.md, APEST_Status).

>>> from apest.config import load_config
>>> from apest.io.codec import OutputEncoder
>>> cfg = load_config()
>>> can_id, data = OutputEncoder(cfg, ["FL"]).estimate("FL", {"ApplicationPressure": 0.4,
...     "LastObservedPressure": None, "ObservationCount": 0, "EstimateSpread": 0.15,
...     "EstimateState": 0})
>>> PublishedDecoder(cfg).decode(can_id, data)
Estimate(wheel='FL', estimate_bar=0.4, last_bar=None, count=0, spread_bar=0.15, state='init')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from apest.config import BUILTIN_DBC, Config
from apest.io.codec import OutputEncoder, load_dbc

#: bits of APEST_Status's StaleInputs and MissingInputs (docs/interface.md)
GROUPS = ((1, "wheel speeds"), (2, "brake pressures"), (4, "driver"), (8, "vehicle"))
#: a J1939 id without its 3 priority bits: the PGN and the source address
_NO_PRIORITY = 0x03FFFFFF


@dataclass(frozen=True)
class Estimate:
    """One APEST_Estimate frame."""

    wheel: str
    estimate_bar: float
    last_bar: float | None  # None: no observation yet (the "not available" code)
    count: int
    spread_bar: float
    state: str


@dataclass(frozen=True)
class Status:
    """One APEST_Status frame."""

    uptime_s: int
    tick_overruns: int
    decode_errors: int
    bus_errors: int
    fit_errors: int
    stale: tuple[str, ...]  # the input groups that are stale
    missing: tuple[str, ...]  # ... and those whose latest value was missing


def groups(mask: int) -> tuple[str, ...]:
    """The names of the input groups in a mask: ``groups(3)`` is speeds and pressures.

    >>> groups(3), groups(0)
    (('wheel speeds', 'brake pressures'), ())
    """
    return tuple(name for bit, name in GROUPS if mask & bit)


class PublishedDecoder:
    """Decodes the frames apest publishes under ``config`` (its wheels, priority and
    source address); :attr:`ids` are their 29-bit ids."""

    def __init__(self, config: Config) -> None:
        wheels = list(config.wheels)
        encoder = OutputEncoder(config, wheels)
        db = load_dbc(BUILTIN_DBC)
        self._by_key: dict[int, tuple[str, Any]] = {}
        for w, (can_id, _, _) in encoder.estimates.items():
            self._by_key[can_id & _NO_PRIORITY] = (w, db.get_message_by_name(f"APEST_Estimate{w}"))
        self.status_id = encoder.status[0]
        self._by_key[self.status_id & _NO_PRIORITY] = ("", db.get_message_by_name("APEST_Status"))
        self.ids = encoder.output_ids
        self.wheels = wheels
        first = db.get_message_by_name(f"APEST_Estimate{wheels[0]}") if wheels else None
        choices = {} if first is None else first.get_signal_by_name("EstimateState").choices
        self._states = {int(k): str(v) for k, v in (choices or {}).items()}

    def decode(self, can_id: int, data: bytes) -> Estimate | Status | None:
        """The frame as an :class:`Estimate` or a :class:`Status`; None if it is not one
        of apest's (or too short to be)."""
        found = self._by_key.get(can_id & _NO_PRIORITY)
        if found is None or len(data) < 8:
            return None
        wheel, msg = found
        raw = msg.decode(bytes(data[:8]), decode_choices=False, scaling=False)
        if not wheel:
            return Status(
                uptime_s=int(raw["Uptime"]),
                tick_overruns=int(raw["TickOverruns"]),
                decode_errors=int(raw["DecodeErrors"]),
                bus_errors=int(raw["BusErrors"]),
                fit_errors=int(raw["FitErrors"]),
                stale=groups(int(raw["StaleInputs"])),
                missing=groups(int(raw["MissingInputs"])),
            )
        sig = msg.get_signal_by_name
        last = int(raw["LastObservedPressure"])
        state = int(raw["EstimateState"])
        return Estimate(
            wheel=wheel,
            estimate_bar=round(raw["ApplicationPressure"] * sig("ApplicationPressure").scale, 3),
            last_bar=None if last >= 0xFB00 else round(last * sig("LastObservedPressure").scale, 3),
            count=int(raw["ObservationCount"]),
            spread_bar=round(raw["EstimateSpread"] * sig("EstimateSpread").scale, 3),
            state=self._states.get(state, str(state)),
        )
