"""The service's configuration error, raised by the config, its expressions, the interchange and the
access file alike; its own module, so that each of them can derive from it without importing the others."""

from __future__ import annotations

from models.errors import HeronError


class ConfigError(HeronError, ValueError):
    """A run config that cannot be used; the message names the file and the fields. `brief`: the same
    for a status line (the first few of many items and how many more), where the message is long."""

    def __init__(self, message: str, brief: str | None = None) -> None:
        super().__init__(message)
        self.brief = brief or message
