"""structlog set-up: JSON lines when stdout is not a terminal (systemd), readable otherwise.

Events are snake_case with key-values, e.g. ``observation_accepted wheel=FL
pressure_bar=0.44``. Call :func:`configure` once at program start.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog


def configure(*, json: bool | None = None, level: str = "info") -> None:
    """Route structlog to stderr; ``json=None`` picks JSON unless stderr is a terminal."""
    if json is None:
        json = not sys.stderr.isatty()
    processors: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    if json:
        processors += [structlog.processors.format_exc_info, structlog.processors.JSONRenderer()]
    else:
        processors.append(structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty()))
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping().get(level.upper(), logging.INFO)
        ),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )


def get_logger(**context: Any) -> Any:
    return structlog.get_logger(**context)


def warning(event: str, **kw: Any) -> None:
    """A warning event: structlog's once :func:`configure` ran, else one readable line on
    stderr (a library call, or a command before it set the log up, still shows it)."""
    if structlog.is_configured():
        structlog.get_logger().warning(event, **kw)
    else:
        pairs = " ".join(f"{k}={v!r}" if isinstance(v, str) and " " in v else f"{k}={v}"
                         for k, v in kw.items())  # fmt: skip
        print(f"apest: warning: {event} {pairs}", file=sys.stderr)


def debug(event: str, **kw: Any) -> None:
    """A debug event (nothing when nobody configured structlog: a debug line is opt-in)."""
    if structlog.is_configured():
        structlog.get_logger().debug(event, **kw)
