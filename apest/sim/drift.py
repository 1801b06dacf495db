"""A brake whose application pressure drifts while the others stay (adjuster wear).

Thesis ch. 8: the estimate is to be "updated continuously" because the application
pressure is not a constant of the truck. As linings and the adjuster wear, the push
rod's rest position moves and the return spring (eq. 2, 8) holds back a different
force: one wheel's application pressure changes slowly, about 0.1 bar over an hour,
while the other brakes stay where they are. The drift is linear in time.

>>> d = Drift(wheel=2, rate_bar_per_h=0.1)
>>> d.at((0.4, 0.4, 0.4, 0.4), 1800.0)
(0.4, 0.4, 0.45, 0.4)
>>> NO_DRIFT.at((0.4, 0.5, 0.3, 0.4), 1e6)
(0.4, 0.5, 0.3, 0.4)
"""

from __future__ import annotations

from dataclasses import dataclass

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class Drift:
    """Wheel ``wheel`` (index FL, FR, RL, RR; -1 = none) drifts by ``rate_bar_per_h``."""

    wheel: int = -1
    rate_bar_per_h: float = 0.0

    @property
    def active(self) -> bool:
        return self.wheel >= 0

    def at(self, base: Quad, t_s: float) -> Quad:
        """Each wheel's application pressure ``t_s`` seconds into the run."""
        if self.wheel < 0:
            return base
        out = list(base)
        out[self.wheel] = base[self.wheel] + self.rate_bar_per_h * t_s / 3600.0
        return (out[0], out[1], out[2], out[3])


NO_DRIFT = Drift()
