"""Where the run store lies unless a command is told: one default for `heron serve` and `heron runs`."""

from __future__ import annotations

import os

ENV, FILE = "HERON_STORE", "heron-runs.sqlite"
HELP = f"run store (SQLite; default ${ENV}, else ./{FILE} in the working directory)"


def default_store() -> str:
    """$HERON_STORE, else (unset or empty) ./heron-runs.sqlite."""
    return os.environ.get(ENV) or FILE
