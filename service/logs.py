"""The one place where logging is configured: structlog for Heron, and the standard library's loggers
(lume-torch, botorch, pyepics, caproto) routed through the same processors, so that in JSON mode every
line is one JSON object with the logger's name, the level and the time.

Modules log with ``structlog.get_logger(__name__)``. Under systemd (stderr is the journal, so
``JOURNAL_STREAM`` is set) each line starts with its syslog priority (``<3>`` for an error), which
journald takes as the entry's PRIORITY and strips: ``journalctl -p warning -u heron`` then works.
A run binds ``run_id`` (structlog contextvars) on every event it logs.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

import structlog

# libraries whose INFO lines are chatter for an operator (lume-torch announces every model it builds)
QUIET_LIBRARIES = ("lume_torch", "botorch", "gpytorch", "linear_operator", "caproto", "distributed", "matplotlib")
# journald's PRIORITY of each level (syslog severities)
PRIORITY = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4, "info": 6, "debug": 7}
_current: dict[str, Any] = {"json": False, "level": "INFO"}


def configure_logging(json: bool = False, level: str = "INFO") -> None:
    """Route structlog and stdlib logging to stderr, as JSON for daemons or console text for people."""
    _current.update(json=json, level=level)
    level_no = logging.getLevelName(level.upper())
    # plain tracebacks: the same text whether or not rich happens to be installed (it renders one in ~1 s)
    console = structlog.dev.ConsoleRenderer(colors=False, exception_formatter=structlog.dev.plain_traceback)
    renderer: Any = structlog.processors.JSONRenderer() if json else console
    shared: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
        structlog.processors.format_exc_info,
    ]
    tail: list[Any] = [renderer, _priority_prefix] if json and "JOURNAL_STREAM" in os.environ else [renderer]
    structlog.configure(
        processors=[*shared, *tail],
        wrapper_class=structlog.make_filtering_bound_logger(level_no),
        logger_factory=_NamedStderrLogger,
        cache_logger_on_first_use=False,
    )
    formatter = structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=shared,
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, *tail],
    )
    handler = logging.StreamHandler(_Stderr())
    handler.setFormatter(formatter)
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level_no)
    for name in QUIET_LIBRARIES:
        logging.getLogger(name).setLevel(max(level_no, logging.WARNING))
    logging.captureWarnings(True)  # Python warnings (e.g. from the acquisition optimizer) as log lines too


def _priority_prefix(logger: Any, method: str, line: Any) -> Any:
    """After the renderer: the line gets journald's priority prefix."""
    level = method if method in PRIORITY else "info"
    return f"<{PRIORITY[level]}>{line}"


class _Stderr:
    """sys.stderr looked up at each write (pytest and daemons replace it), and never failing its caller."""

    def write(self, text: str) -> int:
        try:
            return sys.stderr.write(text)
        except (OSError, ValueError):
            return 0

    def flush(self) -> None:
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass


def current() -> dict[str, Any]:
    """The arguments of the last configure_logging(), for a worker process to log alike."""
    return dict(_current)


class _NamedStderrLogger(structlog.PrintLogger):
    """A print logger that knows its name (for `add_logger_name`) and never fails its caller: a full disk
    under a redirected stderr must not stop a restore."""

    def __init__(self, name: str = "heron", *_: object):
        # Look sys.stderr up per logger, not once at configure time: whoever replaced it since
        # (pytest's capture, a daemon redirecting its output) may have closed the old one.
        super().__init__(sys.stderr)
        self.name = name

    def msg(self, message: str) -> None:
        try:
            super().msg(message)
        except (OSError, ValueError):  # ValueError: the stream was closed
            pass

    log = debug = info = warn = warning = err = error = critical = exception = fatal = failure = msg
