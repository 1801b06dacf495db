"""A small progress bar for long replays, drawn on stderr only when it is a terminal.

>>> bar = Progress(total=100, enabled=False)
>>> bar.update(50); bar.close()
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``update(done)`` redraws at most ten times a second; ``close()`` ends the line."""

    def __init__(
        self,
        total: float,
        *,
        label: str = "replay",
        enabled: bool | None = None,
        stream: TextIO | None = None,
    ) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total = max(float(total), 1.0)
        self.label = label
        self._t0 = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def update(self, done: float, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        frac = min(done / self.total, 0.999)
        width = 30
        filled = int(frac * width)
        elapsed = now - self._t0
        eta = elapsed * (1 - frac) / frac if frac > 0.01 else 0.0
        bar = "#" * filled + "-" * (width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {frac * 100:5.1f}%  eta {eta:5.0f}s  {note}   ")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self.enabled and self._drawn:
            self.stream.write("\r" + " " * 79 + "\r")
            self.stream.flush()
