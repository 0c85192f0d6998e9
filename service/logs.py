"""The one place where structlog is configured.

Modules log with ``structlog.get_logger(__name__)``; the logger's name goes into every event.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog

_current: dict[str, Any] = {"json": False, "level": "INFO"}


def configure_logging(json: bool = False, level: str = "INFO") -> None:
    """Route structlog (and stdlib logging) to stderr, as JSON for daemons or console text for people."""
    _current.update(json=json, level=level)
    level_no = logging.getLevelName(level.upper())
    renderer = structlog.processors.JSONRenderer() if json else structlog.dev.ConsoleRenderer(colors=False)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.stdlib.add_logger_name,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level_no),
        logger_factory=_NamedStderrLogger,
        cache_logger_on_first_use=False,
    )
    logging.basicConfig(level=level_no, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")


def current() -> dict[str, Any]:
    """The arguments of the last configure_logging(), for a worker process to log alike."""
    return dict(_current)


class _NamedStderrLogger(structlog.PrintLogger):
    """A print logger that knows its name, for `add_logger_name`."""

    def __init__(self, name: str = "heron", *_: object):
        # Look sys.stderr up per logger, not once at configure time: whoever replaced it since
        # (pytest's capture, a daemon redirecting its output) may have closed the old one.
        super().__init__(sys.stderr)
        self.name = name
