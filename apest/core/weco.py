"""The Western Electric rules, evaluated one point at a time (thesis ch. 5.2).

Points are standardised deviations z = (x - mean) / std from the reference.
Zones are 1, 2 and 3 standard deviations. The four rules (ch. 5.2):

1. one point beyond 3 sigma;
2. two of the last three points beyond 2 sigma, on the same side;
3. four of the last five points beyond 1 sigma, on the same side;
4. nine consecutive points on the same side of the mean.

The thesis's modified set (ch. 7.3.3) leaves rules 2 and 4 out: ``rules=(1, 3)``.
``side="lower"`` watches only deviations below the mean (a brake can only slow
the wheel); ``"both"`` is the textbook two-sided chart.

>>> w = WecoRules(rules=(1, 3))
>>> [w.update(z) for z in (0.5, -1.5, -1.2, -0.2, -1.1, -1.3)]
[None, None, None, None, None, 3]
>>> w.reset(); w.update(-3.2)
1

:meth:`WecoRules.scan` runs a block of points up to the first firing, as one array:

>>> w.reset(); w.scan(np.array([0.5, -1.5, -1.2, -0.2, -1.1, -1.3, -5.0]))
(5, 3)
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

_MASK3 = 0b111
_MASK5 = 0b11111


def _counts(flags: npt.NDArray[np.bool_], bits: int, width: int) -> npt.NDArray[np.int64]:
    """Per point: how many of the last ``width`` flags are set, the earlier ones in ``bits``."""
    c: npt.NDArray[np.int64] = np.convolve(flags.astype(np.int64), np.ones(width, np.int64))[
        : len(flags)
    ]
    if bits:
        for q in range(min(len(flags), width - 1)):
            c[q] += (bits & ((1 << (width - 1 - q)) - 1)).bit_count()
    return c


def _first(hit: npt.NDArray[np.bool_]) -> int:
    """Index of the first True, or len(hit)."""
    i = int(hit.argmax())
    return i if hit[i] else len(hit)


class WecoRules:
    """Incremental WECO detector; ``update(z)`` returns the rule that fired, or None."""

    __slots__ = (
        "_hi1",
        "_hi2",
        "_lo1",
        "_lo2",
        "_lower_only",
        "_r1",
        "_r2",
        "_r3",
        "_r4",
        "_run",
        "rules",
    )

    def __init__(self, rules: Iterable[int] = (1, 3), side: str = "both") -> None:
        self.rules = tuple(sorted(set(rules)))
        bad = [r for r in self.rules if r not in (1, 2, 3, 4)]
        if bad or not self.rules:
            raise ValueError(f"rules must be a non-empty subset of 1..4, got {self.rules}")
        if side not in ("both", "lower"):
            raise ValueError(f"side must be 'both' or 'lower', got {side!r}")
        self._r1, self._r2, self._r3, self._r4 = (r in self.rules for r in (1, 2, 3, 4))
        self._lower_only = side == "lower"
        self.reset()

    def reset(self) -> None:
        """Forget the history (at the start of each braking event)."""
        # bit histories of the last points: bit 0 is the newest
        self._hi2 = self._lo2 = 0  # beyond 2 sigma, above / below
        self._hi1 = self._lo1 = 0  # beyond 1 sigma
        self._run = 0  # signed run length on one side of the mean

    def update(self, z: float) -> int | None:
        lo_only = self._lower_only
        self._hi2 = ((self._hi2 << 1) | (z > 2.0)) & _MASK3
        self._lo2 = ((self._lo2 << 1) | (z < -2.0)) & _MASK3
        self._hi1 = ((self._hi1 << 1) | (z > 1.0)) & _MASK5
        self._lo1 = ((self._lo1 << 1) | (z < -1.0)) & _MASK5
        run = self._run
        if z > 0.0:
            run = run + 1 if run > 0 else 1
        elif z < 0.0:
            run = run - 1 if run < 0 else -1
        else:
            run = 0
        self._run = run
        if self._r1 and (z < -3.0 or (z > 3.0 and not lo_only)):
            return 1
        if self._r2 and (
            self._lo2.bit_count() >= 2 or (not lo_only and self._hi2.bit_count() >= 2)
        ):
            return 2
        if self._r3 and (
            self._lo1.bit_count() >= 4 or (not lo_only and self._hi1.bit_count() >= 4)
        ):
            return 3
        if self._r4 and (run <= -9 or (not lo_only and run >= 9)):
            return 4
        return None

    def scan(self, z: npt.NDArray[np.float64]) -> tuple[int, int] | None:
        """:meth:`update` on each point up to the first that fires: ``(index, rule)`` or None.

        The state afterwards is the one those updates leave (all points if none fires).
        """
        m = len(z)
        if m == 0:
            return None
        both = not self._lower_only
        firsts: list[tuple[int, int]] = []
        if self._r1:
            hit = z < -3.0
            if both:
                hit |= z > 3.0
            firsts.append((_first(hit), 1))
        for rule, on, sigma, width, need, lo_bits, hi_bits in (
            (2, self._r2, 2.0, 3, 2, self._lo2, self._hi2),
            (3, self._r3, 1.0, 5, 4, self._lo1, self._hi1),
        ):
            if on:
                hit = _counts(z < -sigma, lo_bits, width) >= need
                if both:
                    hit |= _counts(z > sigma, hi_bits, width) >= need
                firsts.append((_first(hit), rule))
        if self._r4:
            run = self._runs(z)
            firsts.append((_first((run <= -9) | ((run >= 9) & both)), 4))
        stop, rule = min(firsts)
        self._advance(z, min(stop, m - 1))
        return None if stop == m else (stop, rule)

    def _runs(self, z: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
        """The signed run length on one side of the mean after each point."""
        m = len(z)
        sign = np.where(z > 0.0, 1, np.where(z < 0.0, -1, 0))
        prev = np.concatenate([[int(np.sign(self._run))], sign[:-1]])
        idx = np.arange(m)
        last_break = np.maximum.accumulate(np.where((sign != prev) | (sign == 0), idx, -1))
        run: npt.NDArray[np.int64] = sign * np.where(
            last_break >= 0, idx - last_break + 1, abs(self._run) + idx + 1
        )
        return run

    def _advance(self, z: npt.NDArray[np.float64], stop: int) -> None:
        """The state after updating on ``z[: stop + 1]``."""
        if stop < 5:
            for x in z[: stop + 1].tolist():
                self.update(x)
            return
        x_stop = float(z[stop])
        run = 0
        if x_stop > 0.0 or x_stop < 0.0:
            seg = z[: stop + 1]
            breaks = np.flatnonzero(~(seg > 0.0) if x_stop > 0.0 else ~(seg < 0.0))
            if breaks.size:
                run = stop - int(breaks[-1])
            else:
                same = (self._run > 0) == (x_stop > 0.0) and self._run != 0
                run = stop + 1 + (abs(self._run) if same else 0)
            run = run if x_stop > 0.0 else -run
        self.reset()  # the bit histories hold the last five points only
        for x in z[stop - 4 : stop + 1].tolist():
            self.update(x)
        self._run = run
