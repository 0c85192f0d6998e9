"""One exception for "an operator command interrupted this", shared by the machine layer (a settle, a
measurement) and the engine (a suggest() under way), so that the run loop handles both alike."""

from __future__ import annotations

import time
from collections.abc import Callable

CancelCheck = Callable[[], bool]  # True once the work under way should stop, e.g. threading.Event.is_set


class Cancelled(Exception):
    """An operator command (STOP/ABORT) interrupted a wait or a computation (a signal, not an error)."""


def check(cancelled: CancelCheck | None, what: str) -> None:
    """Raise Cancelled if `cancelled` says so."""
    if cancelled is not None and cancelled():
        raise Cancelled(f"interrupted while {what}")


def wait(seconds: float, cancelled: CancelCheck | None, what: str, poll: float = 0.05) -> None:
    """Sleep `seconds`, raising Cancelled within `poll` of `cancelled` saying so."""
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        check(cancelled, what)
        time.sleep(min(poll, left))
    check(cancelled, what)
