"""Work a run waits for without being held by it: the store's writes and the prior's recalibration.

A full or frozen disk, or a refit that takes a second, must never keep an ABORT from acting or a
restore from starting. So the store's writes run on a thread of their own (in order), and so does the
recalibration; the run thread waits for either while it watches for ABORT (`Cancelled`). A store write
nobody waits for (a restore's journal, the status at the end of a run) is queued; if it fails,
`on_error` says so. (The engine's suggest() takes ABORT itself: `service.daemon.engine_host`.)
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from typing import Any, TypeVar

import structlog

from service.machine import Cancelled

log = structlog.get_logger(__name__)

T = TypeVar("T")
POLL_S = 0.05  # how often a wait looks at the ABORT flag


class Worker:
    """One thread that runs the submitted calls in order."""

    def __init__(self, name: str):
        self.name = name
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)

    def wait(self, cancelled: Callable[[], bool], fn: Callable[..., T], *args: Any) -> T:
        """`fn(*args)` on the worker; raises Cancelled as soon as `cancelled()` (the call goes on, unwaited for)."""
        future = self._pool.submit(fn, *args)
        while True:
            try:
                return future.result(timeout=POLL_S)
            except concurrent.futures.TimeoutError:
                if cancelled():
                    raise Cancelled(f"aborted while waiting for {self.name}") from None

    def later(
        self, fn: Callable[..., object], *args: Any, on_error: Callable[[BaseException], None] | None = None
    ) -> concurrent.futures.Future:
        """`fn(*args)` on the worker, not waited for; a failure is logged and given to `on_error`."""

        def done(future: concurrent.futures.Future) -> None:
            err = future.exception()
            if err is not None:
                log.error("background call failed", worker=self.name, call=getattr(fn, "__name__", str(fn)),
                          error=f"{type(err).__name__}: {err}")
                if on_error is not None:
                    on_error(err)

        future = self._pool.submit(fn, *args)
        future.add_done_callback(done)
        return future

    def close(self) -> None:
        """Stop taking work; what is queued still runs (a store write must not be lost)."""
        self._pool.shutdown(wait=False)
