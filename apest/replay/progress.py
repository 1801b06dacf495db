"""A progress bar for long replays and fleets: tqdm on stderr, only when it is a terminal.

tqdm is imported only when a bar is drawn, so a replay in a script or under
systemd pays nothing for it.

>>> bar = Progress(total=100, enabled=False)
>>> bar.update(50); bar.close()
"""

from __future__ import annotations

import sys
from typing import Any, TextIO


class Progress:
    """``update(done)`` sets how much of ``total`` is done; ``close()`` clears the line."""

    def __init__(
        self,
        total: float,
        *,
        label: str = "replay",
        unit: str = "B",
        enabled: bool | None = None,
        stream: TextIO | None = None,
    ) -> None:
        stream = stream or sys.stderr
        self._bar: Any = None
        if stream.isatty() if enabled is None else enabled:
            from tqdm import tqdm

            self._bar = tqdm(
                total=max(float(total), 1.0),
                desc=label,
                unit=unit,
                unit_scale=True,
                leave=False,
                file=stream,
                dynamic_ncols=True,
                mininterval=0.1,
            )

    def update(self, done: float, note: str = "") -> None:
        bar = self._bar
        if bar is None:
            return
        bar.update(min(done, bar.total) - bar.n)
        if note:
            bar.set_postfix_str(note, refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
