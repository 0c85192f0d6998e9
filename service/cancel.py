"""One exception for "an operator command interrupted this", shared by the machine layer (a settle, a
measurement) and the engine (a suggest() under way), so that the run loop handles both alike."""

from __future__ import annotations

from collections.abc import Callable

CancelCheck = Callable[[], bool]  # True once the work under way should stop, e.g. threading.Event.is_set


class Cancelled(Exception):
    """An operator command (STOP/ABORT) interrupted a wait or a computation."""


def check(cancelled: CancelCheck | None, what: str) -> None:
    """Raise Cancelled if `cancelled` says so."""
    if cancelled is not None and cancelled():
        raise Cancelled(f"interrupted while {what}")
