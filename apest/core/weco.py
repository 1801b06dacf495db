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


def _window(flags: npt.NDArray[np.bool_], bits: int, width: int) -> npt.NDArray[np.int64]:
    """Per new point: how many of the last ``width`` flags are set, the earlier ones in ``bits``."""
    held = [(bits >> i) & 1 for i in range(width - 2, -1, -1)]  # oldest first
    ext = np.concatenate([np.array(held, dtype=np.int64), flags.astype(np.int64)])
    c = np.concatenate([np.zeros(1, dtype=np.int64), np.cumsum(ext)])
    out: npt.NDArray[np.int64] = c[width:] - c[: len(flags)]
    return out


def _bits_at(flags: npt.NDArray[np.bool_], bits: int, width: int, stop: int) -> int:
    """The bit history (bit 0 newest) after the flags up to index ``stop``."""
    out = 0
    for i in range(width):
        j = stop - i
        f = int(flags[j]) if j >= 0 else (bits >> (i - stop - 1)) & 1
        out |= f << i
    return out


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
        lo2, hi2, lo1, hi1 = z < -2.0, z > 2.0, z < -1.0, z > 1.0
        fired: list[tuple[int, npt.NDArray[np.bool_]]] = []
        if self._r1:
            fired.append((1, (z < -3.0) | ((z > 3.0) & both)))
        if self._r2:
            r2 = _window(lo2, self._lo2, 3) >= 2
            if both:
                r2 |= _window(hi2, self._hi2, 3) >= 2
            fired.append((2, r2))
        sign = np.where(z > 0.0, 1, np.where(z < 0.0, -1, 0))
        prev = np.concatenate([[int(np.sign(self._run))], sign[:-1]])
        idx = np.arange(m)
        last_break = np.maximum.accumulate(np.where((sign != prev) | (sign == 0), idx, -1))
        run = sign * np.where(last_break >= 0, idx - last_break + 1, abs(self._run) + idx + 1)
        if self._r3:
            r3 = _window(lo1, self._lo1, 5) >= 4
            if both:
                r3 |= _window(hi1, self._hi1, 5) >= 4
            fired.append((3, r3))
        if self._r4:
            fired.append((4, (run <= -9) | ((run >= 9) & both)))
        hit = np.flatnonzero(np.logical_or.reduce([f for _, f in fired]))
        stop = int(hit[0]) if hit.size else m - 1
        self._hi2 = _bits_at(hi2, self._hi2, 3, stop)
        self._lo2 = _bits_at(lo2, self._lo2, 3, stop)
        self._hi1 = _bits_at(hi1, self._hi1, 5, stop)
        self._lo1 = _bits_at(lo1, self._lo1, 5, stop)
        self._run = int(run[stop])
        if not hit.size:
            return None
        return stop, next(rule for rule, f in fired if f[stop])
