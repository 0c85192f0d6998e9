"""The one place where structlog is configured."""

from __future__ import annotations

import logging
import sys

import structlog


def configure_logging(json: bool = False, level: str = "INFO") -> None:
    """Route structlog (and stdlib logging) to stderr, as JSON for daemons or console text for people."""
    level_no = logging.getLevelName(level.upper())
    renderer = structlog.processors.JSONRenderer() if json else structlog.dev.ConsoleRenderer(colors=False)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level_no),
        logger_factory=_stderr_logger,
        cache_logger_on_first_use=False,
    )
    logging.basicConfig(level=level_no, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")


def _stderr_logger(*_: object) -> structlog.PrintLogger:
    # Look sys.stderr up per logger, not once at configure time: whoever replaced it since
    # (pytest's capture, a daemon redirecting its output) may have closed the old one.
    return structlog.PrintLogger(sys.stderr)


def get_logger(name: str) -> structlog.stdlib.BoundLogger:
    return structlog.get_logger(name)
