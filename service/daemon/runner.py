"""The daemon's state machine: operator commands, the status the PVs show, and the worker thread.

The caproto event loop only calls `command` (from an executor thread: a START waits there until the
run is accepted or refused) and reads `status`; all machine and engine work happens in one worker
thread (`service.daemon.run`), so a slow settle or GP fit never blocks the PVs. pyepics is used from
this one thread only.

States: IDLE → STARTING → RUNNING → (STOPPING →) DONE; ABORT → RESTORING → IDLE; any fault → FAULT
(the snapshot is restored in the background, retried until the machine answers). After a restart
the daemon is IDLE; RESUME continues a stored run, RESTORE puts back a stored run's snapshot.

Commands: CMD_SEQ advances only for an accepted command (a START once its run has passed every check
before the first write); every refusal sets MSG and LAST_REFUSAL, which stays until the next command.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import queue
import threading
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import structlog
import yaml
from pydantic import ValidationError

from service.config import RunConfig, describe
from service.daemon import seeding, wiring
from service.daemon.background import Worker
from service.daemon.configs import config_path
from service.daemon.engine_host import EngineHost
from service.daemon.run import Run, Signals, StartRefused, restore_stored_run
from service.daemon.status import RunStatus
from service.errors import ConfigError
from service.machine import Guard, Machine, WriteRecord
from service.store import RunStore
from service.text import ending

log = structlog.get_logger(__name__)

STATES = ("IDLE", "STARTING", "RUNNING", "STOPPING", "RESTORING", "DONE", "FAULT")
COMMANDS = ("NONE", "START", "STOP", "ABORT", "RESUME", "RESTORE")
DECISION_WAIT_S = 30.0  # how long `command` waits for a START to be accepted or refused
ENDING_WAIT_S = 10.0  # how long a START, RESUME or RESTORE waits for an ending run to let go of the machine

Decision = concurrent.futures.Future  # resolves to (accepted, message)


class Runner:
    """The daemon's state machine (see the module docstring): commands in, the status out, runs on one thread."""

    def __init__(
        self,
        store: RunStore,
        configs: Path,
        machine_factory: Callable[[], Machine],
        *,
        dry_run: bool = False,
        trusted_models: Sequence[Path] = (),
        engines: EngineHost | None = None,
    ):
        """`engines`: where runs' engines live (a worker process; None: in this process)."""
        self.store = store
        self._engines = engines
        self.configs = Path(configs)
        self.trusted_models = tuple(trusted_models)  # folders a pickled prior model may be loaded from
        self._new_machine = machine_factory  # called only inside Guard(...): no raw machine is kept
        self._lock = threading.Lock()
        self._status = RunStatus(dry_run=dry_run)
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._busy = False
        self._idle = threading.Event()  # set while no job is queued or under way (`_busy` is False)
        self._idle.set()
        self._signals = Signals(stop=threading.Event(), abort=threading.Event(), closing=threading.Event())
        self._store_writer = Worker("store")
        self._thread = threading.Thread(target=self._work, name="heron-run", daemon=True)
        recovered = store.recover_for_later()
        if recovered:
            log.warning("stored late what the store could not take before", n=recovered,
                        source=str(store.fallback_path.name))
        interrupted = store.mark_interrupted()
        unrestored = store.unrestored()
        if unrestored:
            run = store.run(unrestored[-1])
            self._set(unrestored=run.id, msg=f"idle; run {run.id} ({run.status}) may have left the machine away "
                      "from its snapshot: RESTORE it, or START/RESUME to go on")
            log.warning("runs not restored", runs=unrestored, interrupted=interrupted)
        elif interrupted:
            self._set(msg=f"idle; interrupted run {interrupted[-1]} can be RESUMEd or RESTOREd")

    # --- called from the event loop (START and RESUME through an executor: they wait) ------------

    def start(self) -> None:
        """Start the worker thread, which runs each accepted START, RESUME and RESTORE."""
        self._thread.start()

    def status(self) -> RunStatus:
        """A copy of the status the PVs show, taken under the lock."""
        with self._lock:
            return dataclasses.replace(self._status)

    def command(
        self, cmd: str, config: str = "", target_run: str = "", wait: float = DECISION_WAIT_S, seed_run: str = ""
    ) -> tuple[bool, str]:
        """Accept or refuse an operator command; a refusal's reason goes to MSG and LAST_REFUSAL.

        A START or RESUME is decided once its run has passed its checks (or failed them): this waits for
        that up to `wait` seconds, and says "undecided" if it takes longer (CMD_SEQ then tells).
        """
        decision: Decision = concurrent.futures.Future()
        if cmd in ("START", "RESUME", "RESTORE"):
            self._wait_for_an_ending_run()
        with self._lock:
            state = self._status.state
            try:
                why, job = self._check(cmd, state, config, target_run, decision, seed_run)
            except Exception as err:
                log.exception("command check failed", cmd=cmd)
                why, job = f"{type(err).__name__}: {err}", None
            if why is not None:
                return self._refuse(cmd, why, state)
            log.info("command", cmd=cmd, state=state, config=config, target_run=target_run)
            if cmd == "STOP":
                self._accept()
                self._signals.stop.set()
                self._status.state, self._status.msg = "STOPPING", "stopping after the evaluation under way"
            elif cmd == "ABORT":
                self._accept()
                self._signals.abort.set()
                self._status.msg = "aborting: restoring the snapshot"
            else:
                self._busy = True
                self._idle.clear()
                self._signals.stop.clear()
                self._signals.abort.clear()
                if cmd == "RESTORE":
                    self._accept()
                self._status.run_id = ""  # until the run (or the restored one) is known: no stale id
                self._status.state, self._status.msg = {
                    "START": ("STARTING", "starting"),
                    "RESUME": ("STARTING", "resuming"),
                    "RESTORE": ("RESTORING", "restoring"),
                }[cmd]
                self._jobs.put(job)
            if cmd in ("STOP", "ABORT", "RESTORE"):
                return True, self._status.msg
        try:
            return decision.result(timeout=wait)
        except concurrent.futures.TimeoutError:
            return True, f"{cmd} undecided after {wait:g} s: watch CMD_SEQ and MSG"

    def _wait_for_an_ending_run(self) -> None:
        """A run shows its end state (IDLE, DONE, FAULT) before it has let go of the machine: a command
        that comes in between waits for that, rather than be refused as busy in a state that says idle."""
        with self._lock:
            ending = self._busy and self._status.state in ("IDLE", "DONE", "FAULT")
        if ending:
            self._idle.wait(ENDING_WAIT_S)

    def refuse(self, cmd: str, why: str) -> None:
        """A command the PV server itself refused (e.g. a CMD value that is no command)."""
        with self._lock:
            self._refuse(cmd, why, self._status.state)

    def may_change(self, pv: str) -> bool:
        """Whether a PV that describes the run (CONFIG: the config it runs) may change now: not during one."""
        with self._lock:
            if self._busy:
                self._refuse(pv, "it can only change while no run is active: it names the running one",
                             self._status.state)
                return False
            return True

    def set_dry_run(self, on: bool) -> tuple[bool, str]:
        """Turn dry run on or off, unless a run is active (then refused: MSG and LAST_REFUSAL say so)."""
        with self._lock:
            if self._busy:
                return self._refuse("DRY_RUN", "it can only change while no run is active", self._status.state)
            self._status.dry_run = bool(on)
            self._status.msg = f"dry run {'on: nothing will be written' if on else 'off'}"
            return True, self._status.msg

    def close(self, timeout: float = 120.0) -> None:
        """Shut down: an active run is aborted and its snapshot restored first."""
        self._signals.closing.set()
        self._signals.abort.set()
        self._jobs.put(None)
        self._thread.join(timeout)
        self._store_writer.close()
        if self._engines is not None:
            self._engines.close()

    # --- under the lock ------------------------------------------------------------------------

    def _refuse(self, cmd: str, why: str, state: str, outcome: str = "", brief: str = "") -> tuple[bool, str]:
        """LAST_REFUSAL: all of it; MSG: the refusal (`brief`, if given) within its size, with `outcome`
        (what it left as it was) never cut off."""
        tail = (outcome,) if outcome else ()
        self._status.last_refusal = "; ".join((f"{cmd} refused: {why}", *tail))
        self._status.msg = ending(f"{cmd} refused: {brief or why}", *tail)
        log.warning("command refused", cmd=cmd, state=state, reason=why)
        return False, self._status.msg

    def _accept(self) -> None:
        self._status.cmd_seq += 1
        self._status.last_refusal = ""

    def _check(
        self, cmd: str, state: str, config: str, target_run: str, decision: Decision, seed_run: str = ""
    ) -> tuple[str | None, Callable[[], None] | None]:
        """(reason to refuse, None) or (None, the job to run; None for STOP/ABORT)."""
        if cmd not in COMMANDS or cmd == "NONE":
            return f"unknown command {cmd!r}", None
        if cmd == "STOP":
            return (None if state in ("STARTING", "RUNNING") else f"no run to stop (state {state})"), None
        if cmd == "ABORT":
            ok = self._busy and state in ("STARTING", "RUNNING", "STOPPING")
            return (None if ok else f"no run to abort (state {state})"), None
        if self._busy:
            return f"busy ({state}): wait for it to finish, or ABORT", None
        dry = self._status.dry_run
        if cmd == "START":
            try:
                path = config_path(self.configs, config)
                cfg = seeding.with_seed_run(RunConfig.from_yaml(path), seed_run)  # the seed is found at the start
            except ConfigError as err:
                return str(err), None
            return None, partial(self._with_guard, cfg, dry, partial(self._run, cmd, cfg, dry, decision, path.stem))
        try:
            record = self.store.run(target_run.strip() or None)
            stored = _stored_config(record.config_yaml)
        except (KeyError, ConfigError) as err:
            return str(err.args[0]), None
        if cmd == "RESTORE":
            return None, partial(self._with_guard, stored, dry, partial(self._restore, stored, record.id))
        if record.status == "done":
            return f"run {record.id} is complete; START a new one", None
        try:
            cfg = seeding.resumed_config(stored, self.configs, record.config_name)
        except ConfigError as err:
            return str(err), None
        return None, partial(self._with_guard, cfg, dry,
                             partial(self._run, cmd, cfg, dry, decision, record.config_name, resume=record.id))

    # --- the worker ----------------------------------------------------------------------------

    def _set(self, **changes: Any) -> None:
        with self._lock:
            for k, v in changes.items():
                setattr(self._status, k, v)

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except Exception as err:
                log.exception("run failed")
                self._set(state="FAULT", msg=f"FAULT: internal error: {err}")
            finally:
                with self._lock:
                    self._busy = False
                    self._idle.set()

    def _with_guard(self, cfg: RunConfig, dry_run: bool, body: Callable[[Guard, _Journal], None]) -> None:
        """Run `body` with a Guard around a fresh machine: the only machine object a run ever holds."""
        journal = _Journal(self.store, self._store_writer, self._signals.abort.is_set)
        guard = Guard(
            self._new_machine(), cfg.variables, dry_run=dry_run, journal=journal, cancelled=self._signals.abort.is_set
        )
        try:
            body(guard, journal)
        finally:
            guard.close()

    def _run(
        self, cmd: str, cfg: RunConfig, dry_run: bool, decision: Decision, config_file: str, guard: Guard,
        journal: _Journal, resume: str | None = None,
    ) -> None:
        try:
            engine_of = self._engines.engine_of if self._engines is not None else wiring.engine_of
            run = Run.begin(cfg, config_file, guard, self.store, self._store_writer, dry_run, self._signals, self._set,
                            resume, trusted_models=self.trusted_models, engine_of=engine_of)
        except StartRefused as err:
            with self._lock:
                self._status.state, self._status.run_id = "IDLE", ""
                decision.set_result(self._refuse(cmd, str(err), "STARTING", "nothing was written", err.brief))
            return
        with self._lock:
            self._accept()
            self._status.unrestored = ""
            decision.set_result((True, f"run {run.run_id}: {'resumed' if resume else 'started'}"))
        self._store_writer.later(self.store.supersede, run.run_id)
        journal.run_id = run.run_id
        run.execute()

    def _restore(self, cfg: RunConfig, run_id: str, guard: Guard, journal: _Journal) -> None:
        journal.run_id = run_id  # UNRESTORED stays until the restore succeeds
        self._store_writer.later(self.store.supersede, run_id)
        restore_stored_run(cfg, run_id, guard, self.store, self._store_writer, self._set)


class _Journal:
    """The guard's write journal: each write goes to the store under the run's id, once the run exists.

    A write that must be journaled first waits for the commit (ABORT cuts the wait short: nothing is
    written then). A restore's writes are queued; if the store cannot take them they go to the store's
    fallback file (and they are in the log either way).
    """

    def __init__(self, store: RunStore, writer: Worker, cancelled: Callable[[], bool]):
        self.store, self.writer, self.cancelled = store, writer, cancelled
        self.run_id: str | None = None

    def __call__(self, records: Sequence[WriteRecord], wait: bool) -> None:
        run_id = self.run_id
        if run_id is None:
            return
        if wait:
            self.writer.wait(self.cancelled, self.store.log_writes, run_id, records)
        else:
            fallback = lambda _: self._fallback(run_id, records)  # noqa: E731
            self.writer.later(self.store.log_writes, run_id, records, on_error=fallback)

    def _fallback(self, run_id: str, records: Sequence[WriteRecord]) -> None:
        try:
            self.store.keep_for_later(run_id, writes=records)
        except OSError as err:
            log.error("writes not journaled anywhere but this log", run_id=run_id, error=str(err),
                      writes=[(r.pv, r.old, r.new, r.reason) for r in records])


def _stored_config(text: str) -> RunConfig:
    """The config stored with a run (already validated once)."""
    try:
        return RunConfig.model_validate(yaml.safe_load(text))
    except ValidationError as err:
        raise ConfigError(f"stored config: {describe(err)}") from None
