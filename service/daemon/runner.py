"""The daemon's state machine: operator commands, the status the PVs show, and the worker thread.

The caproto event loop only calls `command` (a quick check under a lock) and reads `status`; all
machine and engine work happens in one worker thread (`service.daemon.run`), so a slow settle or GP
fit never blocks the PVs. pyepics is used from this one thread only.

States: IDLE → STARTING → RUNNING → (STOPPING →) DONE; ABORT → RESTORING → IDLE; any fault → FAULT
(the snapshot is restored in the background, retried until the machine answers). After a restart
the daemon is IDLE; RESUME continues a stored run, RESTORE puts back a stored run's snapshot.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import structlog
import yaml
from pydantic import ValidationError

from service.config import ConfigError, RunConfig, describe
from service.daemon import wiring
from service.daemon.run import Run, Signals, StartRefused, restore_stored_run
from service.daemon.samples import Sample
from service.machine import Guard, Machine, WriteRecord
from service.store import RunStore

log = structlog.get_logger(__name__)

STATES = ("IDLE", "STARTING", "RUNNING", "STOPPING", "RESTORING", "DONE", "FAULT")
COMMANDS = ("NONE", "START", "STOP", "ABORT", "RESUME", "RESTORE")

Job = Callable[[], None]


@dataclass
class RunStatus:
    """What the run-control PVs show."""

    state: str = "IDLE"
    msg: str = "idle"
    cmd_seq: int = 0
    step: int = 0
    max_steps: int = 0
    eval: int = 0  # evaluations so far, initial points included
    n_eval: int = 0  # initial points + steps
    obj: float = math.nan
    obj_best: float = math.nan
    obj_unit: str = ""
    var_names: list[str] = field(default_factory=list)
    var_units: list[str] = field(default_factory=list)
    var_low: list[float] = field(default_factory=list)
    var_high: list[float] = field(default_factory=list)
    var_values: list[float] = field(default_factory=list)
    var_best: list[float] = field(default_factory=list)
    var_initial: list[float] = field(default_factory=list)
    prior_w: float = math.nan
    prior_r: float = math.nan
    prior_mae: float = math.nan
    step_time: float = math.nan
    run_id: str = ""
    dry_run: bool = False
    samples: tuple[Sample, ...] = ()  # this run's evaluations since it (re)started, oldest first


class Runner:
    def __init__(
        self, store: RunStore, configs: Path, machine_factory: Callable[[], Machine], *, dry_run: bool = False
    ):
        self.store = store
        self.configs = Path(configs)
        self._new_machine = machine_factory  # called only inside Guard(...): no raw machine is kept
        self._lock = threading.Lock()
        self._status = RunStatus(dry_run=dry_run)
        self._jobs: queue.Queue[Job | None] = queue.Queue()
        self._busy = False
        self._signals = Signals(stop=threading.Event(), abort=threading.Event(), closing=threading.Event())
        self._thread = threading.Thread(target=self._work, name="heron-run", daemon=True)
        interrupted = store.mark_interrupted()
        if interrupted:
            self._set(msg=f"idle; interrupted run {interrupted[-1]} can be RESUMEd or RESTOREd")
            log.warning("interrupted runs found", runs=interrupted)

    # --- called from the event loop ------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def status(self) -> RunStatus:
        with self._lock:
            return dataclasses.replace(self._status)

    def command(self, cmd: str, config: str = "", target_run: str = "", seed_run: str = "") -> tuple[bool, str]:
        """Accept or refuse an operator command; a refusal's reason goes to MSG."""
        with self._lock:
            state = self._status.state
            why, job = self._check(cmd, state, config, target_run, seed_run)
            if why is not None:
                self._status.msg = f"{cmd} refused: {why}"
                log.warning("command refused", cmd=cmd, state=state, reason=why)
                return False, self._status.msg
            self._status.cmd_seq += 1
            log.info("command", cmd=cmd, state=state, config=config, target_run=target_run)
            if cmd == "STOP":
                self._signals.stop.set()
                self._status.state, self._status.msg = "STOPPING", "stopping after the evaluation under way"
            elif cmd == "ABORT":
                self._signals.abort.set()
                self._status.msg = "aborting: restoring the snapshot"
            else:
                self._busy = True
                self._signals.stop.clear()
                self._signals.abort.clear()
                self._status.state, self._status.msg = {
                    "START": ("STARTING", "starting"),
                    "RESUME": ("STARTING", "resuming"),
                    "RESTORE": ("RESTORING", "restoring"),
                }[cmd]
                self._jobs.put(job)
            return True, self._status.msg

    def set_dry_run(self, on: bool) -> tuple[bool, str]:
        with self._lock:
            if self._busy:
                self._status.msg = "DRY_RUN refused: it can only change while no run is active"
                return False, self._status.msg
            self._status.dry_run = bool(on)
            self._status.msg = f"dry run {'on: nothing will be written' if on else 'off'}"
            return True, self._status.msg

    def close(self, timeout: float = 120.0) -> None:
        """Shut down: an active run is aborted and its snapshot restored first."""
        self._signals.closing.set()
        self._signals.abort.set()
        self._jobs.put(None)
        self._thread.join(timeout)

    def _check(
        self, cmd: str, state: str, config: str, target_run: str, seed_run: str = ""
    ) -> tuple[str | None, Job | None]:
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
                cfg = wiring.load_config(self.configs, config)
                cfg, _ = wiring.resolve_seed(wiring.with_seed_run(cfg, seed_run), self.store)  # SEED_RUN
            except ConfigError as err:
                return str(err), None
            return None, lambda: self._with_guard(cfg, dry, lambda guard, journal: self._run(cfg, guard, journal, dry))
        try:
            record = self.store.run(target_run.strip() or None)
            cfg = _stored_config(record.config_yaml)
        except (KeyError, ConfigError) as err:
            return str(err.args[0]), None
        if cmd == "RESTORE":
            return None, lambda: self._with_guard(
                cfg, dry, lambda guard, journal: self._restore(cfg, record.id, guard, journal)
            )
        if record.status == "done":
            return f"run {record.id} is complete; START a new one", None
        return None, lambda: self._with_guard(
            cfg, dry, lambda guard, journal: self._run(cfg, guard, journal, dry, resume=record.id)
        )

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
                self._set(state="FAULT", msg=f"FAULT: internal error: {err}"[:255])
            finally:
                with self._lock:
                    self._busy = False

    def _with_guard(self, cfg: RunConfig, dry_run: bool, body: Callable[[Guard, _Journal], None]) -> None:
        """Run `body` with a Guard around a fresh machine: the only machine object a run ever holds."""
        journal = _Journal(self.store)
        guard = Guard(self._new_machine(), cfg.variables, dry_run=dry_run, journal=journal)
        try:
            body(guard, journal)
        finally:
            guard.close()

    def _run(self, cfg: RunConfig, guard: Guard, journal: _Journal, dry_run: bool, resume: str | None = None) -> None:
        try:
            run = Run.begin(cfg, guard, self.store, dry_run, self._signals, self._set, resume=resume)
        except StartRefused as err:
            self._set(state="IDLE", msg=f"start refused: {err}; nothing was written"[:255])
            return
        journal.run_id = run.run_id
        run.execute()

    def _restore(self, cfg: RunConfig, run_id: str, guard: Guard, journal: _Journal) -> None:
        journal.run_id = run_id
        restore_stored_run(cfg, run_id, guard, self.store, self._set)


class _Journal:
    """The guard's write journal: each write goes to the store under the run's id, once the run exists."""

    def __init__(self, store: RunStore):
        self.store = store
        self.run_id: str | None = None

    def __call__(self, records: Sequence[WriteRecord]) -> None:
        if self.run_id is not None:
            self.store.log_writes(self.run_id, records)


def _stored_config(text: str) -> RunConfig:
    """The config stored with a run (already validated once)."""
    try:
        return RunConfig.model_validate(yaml.safe_load(text))
    except ValidationError as err:
        raise ConfigError(f"stored config: {describe(err)}") from None
