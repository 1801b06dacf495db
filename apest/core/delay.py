"""A fixed delay of n samples, to keep signals in phase with the derivative.

The causal symmetric difference (:mod:`apest.core.derivative`) describes sample
k - h; the pressure and time paired with it must be those of sample k - h too
(thesis ch. 6.4: both signals must be in phase for the point of deviation).

>>> d = DelayLine(2)
>>> [d.update(x) for x in (1.0, 2.0, 3.0, 4.0)]
[None, None, 1.0, 2.0]
"""

from __future__ import annotations

from typing import Generic, TypeVar

T = TypeVar("T")


class DelayLine(Generic[T]):
    """``update(x)`` returns the value given n updates ago (None while filling)."""

    __slots__ = ("_buf", "_i", "n")

    def __init__(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"delay must be >= 0, got {n}")
        self.n = n
        self._buf: list[T | None] = [None] * (n + 1)
        self._i = 0

    def reset(self) -> None:
        self._buf = [None] * (self.n + 1)
        self._i = 0

    @property
    def seen(self) -> int:
        """Values given since the last reset."""
        return self._i

    def history(self) -> list[T]:
        """The last ``min(seen, n)`` values given, oldest first (what the next outputs are)."""
        n1, i = self.n + 1, self._i
        out: list[T] = []
        for g in range(max(0, i - self.n), i):
            x = self._buf[g % n1]
            assert x is not None
            out.append(x)
        return out

    def load(self, tail: list[T], seen: int) -> None:
        """Be as if ``seen`` values were given, the last of them ``tail`` (oldest first)."""
        n1 = self.n + 1
        self._buf = [None] * n1
        self._i = seen
        take = tail[len(tail) - min(len(tail), self.n, seen) :]
        for j, x in enumerate(take):
            self._buf[(seen - len(take) + j) % n1] = x

    def update(self, x: T) -> T | None:
        n1 = self.n + 1
        self._buf[self._i % n1] = x
        self._i += 1
        if self._i <= self.n:
            return None
        return self._buf[self._i % n1]
