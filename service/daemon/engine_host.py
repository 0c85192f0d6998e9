"""The engine in its own process, so that its compute and the daemon's Channel Access server never
share an interpreter (and its GIL), and a runaway computation can be stopped from outside.

`EngineHost` keeps one worker process warm (spawned when the daemon starts; torch, BoTorch and the
engine are imported there while the PVs are already served). `EngineHost.engine_of` has the
signature of `wiring.engine_of` and returns a `RemoteEngine`: the same calls as an in-process
`Engine` (the `Tuner` protocol), each a message to the worker.

Cancelling a suggest() under way, the API the run loop uses for ABORT::

    x = engine.suggest(current, cancelled=signals.abort.is_set)   # raises service.cancel.Cancelled

While a call is under way the caller polls `cancelled` every 20 ms. Once it is true, the worker is
told through a shared flag, which the engine checks at every fit iteration and acquisition
evaluation (service.engine.Engine.suggest): the call raises Cancelled within milliseconds, with the
worker and its engine intact. A worker that does not answer within `cancel_grace` seconds (stuck in
one long torch call) is killed instead, and a fresh one is spawned in the background; so is one that
exceeds `call_timeout` (then RuntimeError: the run faults). Either way the call returns within
`cancel_grace` of the request. An engine whose worker was killed cannot be used again (RuntimeError);
`engine_of(cfg, model, evaluations)` rebuilds one from the stored evaluations, as RESUME does.

While the machine measures a suggested point the worker would be idle, so it fits the next step's
hyperparameters then (`Engine.fit_ahead`) and the fit leaves the step; it gives up at the daemon's
next message, and that suggest() fits as before.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import multiprocessing.connection
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import structlog

from service.cancel import CancelCheck, Cancelled
from service.config import RunConfig
from service.engine.state import EngineState
from service.problem import Observation

log = structlog.get_logger(__name__)

POLL_S = 0.02


class Tuner(Protocol):
    """What a run needs of its engine: service.engine.Engine in-process, or a RemoteEngine."""

    def suggest(
        self, current: Mapping[str, float] | None = None, cancelled: CancelCheck | None = None
    ) -> dict[str, float]:
        """The next setpoints, {name: value} of every variable; Cancelled soon after `cancelled` turns true."""

    def observe(self, x: Mapping[str, float], y: float, constraints: Mapping[str, float] | None = None) -> None:
        """Add one evaluation: the objective `y` at `x`, with each constraint's measured value."""

    def prior_prediction(self, x: Mapping[str, float]) -> float | None:
        """The prior's objective at `x`, or None with the constant prior."""

    def set_prior(self, module: Any, constraint_priors: Mapping[str, Any] | None = None) -> None:
        """Use `module` as the prior mean from now on (None: constant prior), `constraint_priors` for theirs."""

    @property
    def state(self) -> EngineState:
        """Where the engine stands."""


EngineFactory = Callable[[RunConfig, Any, Sequence[Observation]], Tuner]


class EngineHost:
    """One warm engine worker process, replaced when it had to be killed."""

    def __init__(self, call_timeout: float = 600.0, cancel_grace: float = 0.5, start_timeout: float = 300.0):
        """`call_timeout`: the most one call may take (a runaway is killed); `cancel_grace`: how long a
        cancelled call may take to stop by itself; `start_timeout`: for a new worker's imports."""
        self.call_timeout, self.cancel_grace, self.start_timeout = call_timeout, cancel_grace, start_timeout
        self._context = multiprocessing.get_context("spawn")  # never fork a process with threads and sockets
        self._lock = threading.Lock()
        self._worker: _Worker | None = None

    def start(self) -> None:
        """Spawn the worker now (it imports the engine while the caller goes on)."""
        with self._lock:
            if self._worker is None or not self._worker.alive:
                self._worker = _Worker(self._context)

    def engine_of(
        self, cfg: RunConfig, prior_model: Any, evaluations: Sequence[Observation] = ()
    ) -> RemoteEngine:
        """A fresh engine in the worker, or one rebuilt there from stored evaluations (resume)."""
        self.start()
        assert self._worker is not None
        engine = RemoteEngine(self, self._worker)
        engine.call("build", cfg, prior_model, list(evaluations))
        return engine

    def replace(self, worker: _Worker, why: str) -> None:
        """Kill `worker` and spawn its successor in the background."""
        log.warning("engine worker killed", why=why, pid=worker.process.pid)
        worker.kill()
        threading.Thread(target=self.start, name="heron-engine-spawn", daemon=True).start()

    def close(self) -> None:
        """Stop the worker (killed if it has not ended within 5 s); a later engine_of() spawns a new one."""
        with self._lock:
            if self._worker is not None:
                self._worker.stop()
                self._worker = None


class RemoteEngine:
    """An Engine living in the host's worker process (see the module docstring)."""

    def __init__(self, host: EngineHost, worker: _Worker):
        self._host, self._worker = host, worker

    def suggest(
        self, current: Mapping[str, float] | None = None, cancelled: CancelCheck | None = None
    ) -> dict[str, float]:
        """The worker engine's suggest(); `cancelled` is polled every POLL_S and passed on through the shared flag."""
        return self.call("suggest", None if current is None else dict(current), cancelled=cancelled)

    def observe(self, x: Mapping[str, float], y: float, constraints: Mapping[str, float] | None = None) -> None:
        """The worker engine's observe()."""
        self.call("observe", dict(x), y, None if constraints is None else dict(constraints))

    def prior_prediction(self, x: Mapping[str, float]) -> float | None:
        """The worker engine's prior_prediction()."""
        return self.call("prior_prediction", dict(x))

    def set_prior(self, module: Any, constraint_priors: Mapping[str, Any] | None = None) -> None:
        """The worker engine's set_prior(); `module` is pickled to the worker."""
        self.call("set_prior", module, None if constraint_priors is None else dict(constraint_priors))

    @property
    def state(self) -> EngineState:
        """The worker engine's state."""
        return self.call("state")

    def call(self, method: str, *args: Any, cancelled: CancelCheck | None = None) -> Any:
        """Call `method` on the worker's engine and wait for the answer; the engine's exception is raised here.

        One call at a time per worker; a new worker's imports are waited for first, outside call_timeout.
        Cancelled or RuntimeError (the worker killed) as the module docstring says."""
        worker = self._worker
        if not worker.alive:
            raise RuntimeError("the engine's worker process was stopped; rebuild the engine (RESUME)")
        with worker.lock:
            try:  # a worker that dies at any point of the exchange is one error, naming how it ended
                if not worker.ready:  # its imports, not counted against call_timeout
                    self._wait(worker, "starting", self._host.start_timeout, cancelled)
                    worker.conn.recv()
                    worker.ready = True
                worker.cancel.value = False
                worker.conn.send((method, args))
                self._wait(worker, method, self._host.call_timeout, cancelled)
                ok, value = worker.conn.recv()
            except (EOFError, OSError):
                raise self._died(worker) from None
        if not ok:
            raise value
        return value

    def _wait(self, worker: _Worker, method: str, timeout: float, cancelled: CancelCheck | None) -> None:
        """Until the worker answers; Cancelled or RuntimeError (worker killed) if it takes too long."""
        deadline = time.monotonic() + timeout
        asked_at: float | None = None
        while not self._answered(worker):
            now = time.monotonic()
            if asked_at is None and cancelled is not None and cancelled():
                if not worker.ready:  # still importing, nothing of ours under way: leave it to finish
                    raise Cancelled("cancelled while the engine's worker was starting")
                worker.cancel.value = True
                asked_at = now
            if asked_at is not None and now - asked_at > self._host.cancel_grace:
                self._host.replace(worker, f"{method} did not stop within {self._host.cancel_grace} s of ABORT")
                raise Cancelled(f"{method} cancelled; the engine's worker was stopped")
            if now > deadline:
                self._host.replace(worker, f"{method} ran past {timeout} s")
                raise RuntimeError(f"engine {method} took longer than {timeout:.0f} s; stopped")

    def _answered(self, worker: _Worker) -> bool:
        try:
            return worker.conn.poll(POLL_S)
        except (EOFError, OSError):
            raise self._died(worker) from None

    def _died(self, worker: _Worker) -> RuntimeError:
        code = worker.process.exitcode
        worker.kill()
        return RuntimeError(f"the engine's worker process ended (exit code {code})")


class _Worker:
    """The parent's handle on one worker process."""

    def __init__(self, context: Any):
        self.conn, child = context.Pipe()
        # A lock-free shared flag, not an Event: a daemon killed outright then leaves no named semaphores
        # behind (the resource tracker would report them on stderr, outside the JSON log).
        self.cancel = context.RawValue(ctypes.c_bool, False)
        self.lock = threading.Lock()
        self.ready = False  # it says so once its imports are done
        from service import logs

        self.process = context.Process(
            target=_serve, args=(child, self.cancel, logs.current()), name="heron-engine", daemon=True
        )
        self.process.start()
        child.close()
        log.info("engine worker started", pid=self.process.pid)

    @property
    def alive(self) -> bool:
        return self.process.is_alive()

    def kill(self) -> None:
        self.process.kill()
        self.process.join(5.0)
        self.conn.close()

    def stop(self) -> None:
        if self.alive:
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.process.join(5.0)
        if self.alive:
            self.kill()


# --- the worker process ---------------------------------------------------------------------------


def _serve(conn: multiprocessing.connection.Connection, cancel: Any, log_settings: dict[str, Any]) -> None:
    """The worker's loop: one engine at a time, built by "build", then called by name."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the daemon's shutdown stops it, not a terminal's ^C
    from service import logs

    logs.configure_logging(**log_settings)
    import service.engine.engine  # noqa: F401 - torch and BoTorch: imported here, once, while the daemon serves

    try:
        _answer_calls(conn, cancel)
    except (EOFError, OSError):  # the daemon is gone (killed, say): nobody is left to answer
        return


def _answer_calls(conn: multiprocessing.connection.Connection, cancel: Any) -> None:
    from service.daemon import wiring

    conn.send("ready")
    engine: Any = None
    while True:
        message = conn.recv()
        if message is None:
            return
        method, args = message
        try:
            if method == "build":
                cfg, prior_model, evaluations = args
                engine = wiring.engine_of(cfg, prior_model, evaluations)
                value = None
            elif method == "suggest":
                value = engine.suggest(args[0], cancelled=lambda: cancel.value)
            elif method == "state":
                value = engine.state
            else:
                value = getattr(engine, method)(*args)
            reply = (True, value)
        except Exception as err:  # noqa: BLE001 - every error goes back to the caller, who raises it
            reply = (False, err)
        try:
            conn.send(reply)
        except OSError:
            raise
        except Exception as err:  # noqa: BLE001 - e.g. an exception that cannot be pickled: say what it was
            conn.send((False, RuntimeError(f"engine {method}: {reply[1]!r} (not transferable: {err})")))
        if method == "suggest" and reply[0]:
            # The machine now moves to the point and measures it: fit the next step's hyperparameters
            # meanwhile, and give up as soon as the daemon asks anything (that suggest() then fits itself).
            try:
                engine.fit_ahead(cancelled=conn.poll)
            except Exception:  # the next suggest() fits again and reports what fails
                log.exception("fit ahead failed")
