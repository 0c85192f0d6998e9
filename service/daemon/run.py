"""One run, from its first write to its end action: the loop of suggest → move → settle → measure →
observe → store, and what happens when it ends, is stopped, aborted or faults.

A `Run` is built whole by `Run.begin`, which does everything that can fail before the first write
(connections, write access, the setpoints' drive limits, snapshot, the ramps, the prior, the engine); a
failure there refuses the start and writes nothing. Every machine write goes through the run's `Guard`.
The run reports its progress through `report`, the runner's status setter.

Safety: however a run ends, the machine goes back first (`Guard.restore`, from the snapshot held in
memory, retried until `restore_timeout`), and only then is the outcome recorded. The store's writes
run in the background (`service.daemon.background`) and the engine's suggest() takes the ABORT flag,
so a stalled store or a long suggest() never delays an ABORT.
"""

from __future__ import annotations

import concurrent.futures
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import structlog

from models.errors import HeronError
from service.cancel import check, wait
from service.config import RunConfig
from service.daemon import seeding, wiring
from service.daemon.background import Worker
from service.daemon.samples import Sample, nan_if_none
from service.errors import ConfigError
from service.expression import Expression
from service.machine import Cancelled, Guard, MachineFault, Measurement, SetpointChanged
from service.store import Evaluation, RunStore
from service.text import clip, ending, listed

if TYPE_CHECKING:  # torch: imported where the engine runs (service.daemon.engine_host), not to serve PVs
    from models.base import MachineModel
    from service.daemon.engine_host import EngineFactory, Tuner
    from service.problem import Observation

log = structlog.get_logger(__name__)

Report = Callable[..., None]  # report(state=..., msg=..., step=...): the runner's status setter
RECORD_WAIT_S = 2.0  # how long the final state waits for the store to hold a run's outcome


class AbortConditionMet(MachineFault):
    """A configured abort condition (e.g. beam lost) fired."""


class CriticalConstraintViolated(AbortConditionMet):
    """A critical constraint did not hold: the run ends as for an abort condition (fault, end action restore)."""


class StartRefused(HeronError):
    """Something a run needs before its first write is missing; nothing was written. `brief`: the
    reason for a status line."""

    def __init__(self, message: str, brief: str | None = None):
        super().__init__(message)
        self.brief = brief or message


# What a START meets on a machine or config that is not ready: a refusal, not a defect
_REFUSALS = (ConfigError, MachineFault, Cancelled)


class Stopped(Exception):
    """STOP: finish the evaluation under way, then the end action (a signal, not an error)."""


@dataclass(frozen=True)
class Signals:
    """What the runner tells a run while it works."""

    stop: threading.Event
    abort: threading.Event
    closing: threading.Event


@dataclass(frozen=True)
class StartPlan:
    """What a START or RESUME settled before the first write; the run executes it and changes none of it."""

    cfg: RunConfig  # the config as run: bounds inside the drive limits
    run_id: str
    snapshot: Mapping[str, float]  # the setpoints to restore, by PV (a RESUME: its first start's)
    start: Mapping[str, float]  # where the machine was at this start, by variable
    done: tuple[Evaluation, ...]  # a RESUME's stored evaluations
    dry_run: bool
    prior_model: MachineModel | None  # the machine model behind the prior, for online recalibration
    seed: seeding.Seed | None  # an earlier run's evaluations, the engine's data before this run's first
    note: str = ""  # said when the run starts (e.g. which bounds were clipped)


class Run:
    """One run's state as it goes; `execute` drives its plan to the end."""

    def __init__(
        self, plan: StartPlan, engine: Tuner, guard: Guard, store: RunStore, store_writer: Worker, signals: Signals,
        report: Report,
    ):
        self.plan, self.engine, self.guard, self.store = plan, engine, guard, store
        self.cfg, self.run_id = plan.cfg, plan.run_id  # read often; the plan is frozen, so they cannot drift
        self.store_writer, self.recalibrator = store_writer, Worker("recalibration")
        self.signals, self.report = signals, report
        cfg = self.cfg
        self.samples: list[Sample] = []  # this session's evaluations, for the PVs' per-evaluation updates
        self.n_initial = 0
        self.expression = Expression(cfg.objective.expression or "", cfg.objective.pvs)
        abort_pvs = (cfg.objective.pvs.get(a.channel, a.channel) for a in cfg.abort)
        constraint_pvs = (pv for c in cfg.constraints for pv in c.aliases.values())
        self.channels = list(dict.fromkeys([*cfg.objective.pvs.values(), *abort_pvs, *constraint_pvs]))
        self.constraint_expressions = [Expression(c.source, c.aliases) for c in cfg.constraints]
        self.watch = [v.readback_pv for v in cfg.variables] + self.channels
        self.evaluations: list[Evaluation] = []
        self.best_x: dict[str, float] | None = None
        self.best_y: float | None = None
        self.n_observed = 0
        self.violations = {c.name: 0 for c in cfg.constraints}  # evaluations on which each did not hold
        self.n_infeasible = 0
        for e in plan.done:
            self._track(e)
        self.step = max((e.step for e in plan.done), default=0)
        self.last_x = dict(plan.done[-1].x) if plan.done else dict(plan.start)  # where the last evaluation put it
        self.t_end = time.perf_counter()  # when the last evaluation was done

    @classmethod
    def begin(
        cls,
        cfg: RunConfig,
        config_file: str,
        guard: Guard,
        store: RunStore,
        store_writer: Worker,
        dry_run: bool,
        signals: Signals,
        report: Report,
        resume: str | None = None,
        trusted_models: Sequence[Path] = (),
        engine_of: EngineFactory = wiring.engine_of,
    ) -> Run:
        """Check and build everything before the first write, then create (or reopen) the run in the store.

        Raises StartRefused with the reason if anything is missing; nothing is then written anywhere.
        `config_file`: the configs folder's name of the file `cfg` came from, stored with the run (RESUME
        tightens the run by it). `trusted_models`: the folders a pickled prior model may be loaded from
        (`heron serve --trusted-models`).
        """
        aborted = signals.abort.is_set  # ABORT while STARTING: refused between any two of the checks
        try:
            prior_model = wiring.load_prior_model(cfg, trusted_models)  # first: a bad model reads no PV
            cfg, seed_source = seeding.find_seed(cfg, store)  # first too: nor does an unknown or unlike seed
            check(aborted, "starting")
            _check_connected(cfg, guard)
            if not dry_run:
                _check_write_access(cfg, guard)
            cfg, clipped = _fit_drive_limits(cfg, guard)
            seed = seed_source.inside(cfg) if seed_source else None  # inside the bounds as they now are
            check(aborted, "starting")
            current_sp = guard.snapshot(cfg.setpoints)
            current = {v.name: current_sp[v.setpoint_pv] for v in cfg.variables}
            if resume is None:
                _check_ramps(cfg, guard, current_sp, cfg.initial_points(current))
            done = tuple(store.evaluations(resume)) if resume else ()
            pairs = [] if seed is None else list(seed.pairs)
            check(aborted, "starting")
            # in-process, or EngineHost.engine_of: a worker process of its own
            engine = engine_of(cfg, prior_model, pairs + _observed_inside(cfg, done))
            check(aborted, "starting")
            wait, never = store_writer.wait, _never
            if resume is None:
                stored = cfg.with_paths_resolved().to_yaml()  # a RESUME from anywhere finds the model files
                seeded = "" if seed is None else seed.describe()
                run_id = wait(never, store.create_run, config_file, stored, cfg.objective.direction, dry_run, seeded)
                wait(never, store.save_snapshot, run_id, current_sp)
                snapshot = current_sp
            else:
                run_id, snapshot = resume, store.snapshot(resume)
                guard.allow(snapshot)
                wait(never, store.set_status, run_id, "running", "resumed")
                if not dry_run:
                    wait(never, store.set_restore, run_id, "pending")
        except _REFUSALS as err:  # the operator's to fix, as MSG says: no traceback
            log.warning("start refused", reason=str(err))
            raise StartRefused(str(err), getattr(err, "brief", None)) from err
        except Exception as err:  # Heron's to fix
            log.exception("start refused")
            raise StartRefused(str(err), getattr(err, "brief", None)) from err
        note = f"; bounds clipped to the drive limits: {', '.join(clipped)}" if clipped else ""
        plan = StartPlan(cfg, run_id, MappingProxyType(dict(snapshot)), MappingProxyType(current), done, dry_run,
                         prior_model, seed, note)
        return cls(plan, engine, guard, store, store_writer, signals, report)

    # --- the loop ---------------------------------------------------------------------------------

    def execute(self) -> None:
        """Initial points (for a new run), the steps, the end action; however it ends, the machine is put
        back (snapshot or best point) before the outcome is recorded. Every event it logs names the run."""
        with structlog.contextvars.bound_contextvars(run_id=self.run_id):
            self._execute()

    def _execute(self) -> None:
        cfg, plan = self.cfg, self.plan
        names = [v.name for v in cfg.variables]
        resumed = bool(self.evaluations)
        start = plan.start
        points = [] if resumed else cfg.initial_points(start)
        self.n_initial = sum(e.kind == "initial" for e in self.evaluations) if resumed else len(points)
        seeded = "" if plan.seed is None else f"; {plan.seed.describe()}"
        self.report(
            state="STOPPING" if self.signals.stop.is_set() else "RUNNING", run_id=self.run_id, step=self.step,
            max_steps=cfg.steps, var_names=names, var_initial=[plan.snapshot[v.setpoint_pv] for v in cfg.variables],
            var_values=[start[n] for n in names], obj=math.nan, obj_best=nan_if_none(self.best_y),
            var_best=self._best_list(), prior_w=math.nan, prior_r=math.nan, prior_mae=math.nan, step_time=math.nan,
            var_units=[v.unit for v in cfg.variables], var_low=[v.low for v in cfg.variables],
            var_high=[v.high for v in cfg.variables], obj_unit=cfg.objective.unit, eval=len(self.evaluations),
            n_eval=self.n_initial + cfg.steps, samples=(),
            con_names=[c.name for c in cfg.constraints], con_limits=[c.limit for c in cfg.constraints],
            con_values=[math.nan] * len(cfg.constraints), con_prior_w=[math.nan] * len(cfg.constraints),
            con_violations=[float(self.violations[c.name]) for c in cfg.constraints], violations=self.n_infeasible,
            msg=f"run {self.run_id}: {'resumed' if resumed else 'started'} "
            f"({cfg.name}{', dry run' if plan.dry_run else ''}){plan.note}{seeded}",
        )
        log.info("run", run_id=self.run_id, config=cfg.name, resumed=resumed, dry_run=plan.dry_run, seeded=seeded)
        try:
            try:
                if not resumed:
                    for point in points:
                        self._between_steps()
                        self._evaluate(point, "initial", move=point != start)
                while self.step < cfg.steps:
                    self._between_steps()
                    t0 = time.perf_counter()
                    # the travel box is centred on the last evaluated point, moved into the (maybe tightened)
                    # bounds; ABORT cancels the suggestion under way (Cancelled)
                    x = self.engine.suggest(cfg.clamped(self.last_x), cancelled=self.signals.abort.is_set)
                    self.step += 1
                    self._evaluate(x, "step", suggest_s=time.perf_counter() - t0, between_s=t0 - self.t_end)
            except Stopped:
                pass
            self._finish()
        except Cancelled:
            self._end("aborted", None)
        except Exception as err:
            log.exception("fault", run_id=self.run_id)
            self._end("fault", err)
        finally:
            self.recalibrator.close()

    def _between_steps(self) -> None:
        if self.signals.abort.is_set():
            raise Cancelled("abort")
        if self.signals.stop.is_set():
            raise Stopped

    def _settle(self, cancellable: bool = True) -> float:
        """Wait for the readbacks; ABORT interrupts it, except while restoring (`cancellable` False)."""
        cancelled = self.signals.abort.is_set if cancellable else _never
        s = self.cfg.settle
        return self.guard.settle(self.cfg.variables, s.timeout, s.poll, cancelled=cancelled)

    def _evaluate(
        self, x: Mapping[str, float], kind: str, suggest_s: float = 0.0, move: bool = True, between_s: float = 0.0
    ) -> None:
        """Move to x, settle, measure, observe, store. `between_s`: bookkeeping since the last one."""
        cfg, guard = self.cfg, self.guard
        t0 = time.perf_counter()
        settle_s = 0.0

        def settle() -> None:
            nonlocal settle_s
            settle_s += self._settle()

        if move:
            reason = f"{kind} {self.step}" if kind == "step" else "initial point"
            guard.move({v.setpoint_pv: x[v.name] for v in cfg.variables}, reason, settle)
        if cfg.settle.delay:
            wait(cfg.settle.delay, self.signals.abort.is_set, "waiting out the settle delay")
            settle_s += cfg.settle.delay
        t_moved = time.perf_counter()
        o = cfg.objective
        m = guard.measure_objective(
            self.expression, o.pvs, o.shots, watch=self.watch, max_retries=o.max_retries,
            shot_interval=o.shot_interval, cancelled=self.signals.abort.is_set,
        )
        t_measured = time.perf_counter()
        moved = self._moved_under_the_run()
        self._check_abort_conditions(m)
        values = self._constraint_values(m)
        held = {c.name: c.held(values[c.name]) for c in cfg.constraints}
        try:
            prediction = self.engine.prior_prediction(x)
        except ValueError:  # x outside the problem (a start outside the bounds)
            prediction = None
        observed, flags = not self.plan.dry_run and moved is None, list(m.flags)
        flags += [f"constraint violated: {c.describe(values[c.name])}" for c in cfg.constraints if not held[c.name]]
        if moved is not None:
            flags.append(f"not observed: {moved}")
        if observed:
            try:
                if any(v is None for v in values.values()):
                    raise ValueError(f"constraints not finite: {[n for n, v in values.items() if v is None]}")
                measured = {n: v for n, v in values.items() if v is not None}
                self.engine.observe(x, m.objective, measured if cfg.constraints else None)
            except ValueError as err:  # e.g. the machine started outside the bounds
                observed = False
                flags.append(f"not observed: {err}")
        t_observed = time.perf_counter()
        st = self.engine.state
        e = Evaluation(
            idx=len(self.evaluations), step=self.step, kind=kind, x=dict(x), objective=m.objective, observed=observed,
            readbacks={v.name: m.values[v.readback_pv] for v in cfg.variables},
            channel_values={n: m.values[n] for n in self.channels}, severity=m.severity, flags=flags,
            prior_prediction=prediction, prior_w=st.prior_w, prior_r=st.prior_r, prior_mae=st.prior_mae,
            timings={"suggest": suggest_s, "write": t_moved - t0 - settle_s, "settle": settle_s,
                     "measure": t_measured - t_moved, "observe": t_observed - t_measured},
            constraints=values, held=held,
            constraint_priors={c.name: {"prior_w": c.prior_w, "prior_r": c.prior_r, "prior_mae": c.prior_mae}
                               for c in st.constraints},
        )
        # logged whole first (the log keeps it if the store cannot), committed before the next write; an ABORT
        # does not wait for a slow store
        log.info("evaluation", run_id=self.run_id, idx=e.idx, step=self.step, kind=kind, x=e.x, objective=m.objective,
                 observed=observed, prior_w=st.prior_w, prior_r=st.prior_r, constraints=values or None,
                 feasible=e.feasible if values else None)
        self.store_writer.wait(self.signals.abort.is_set, self.store.add_evaluation, self.run_id, e)
        e.timings["store"] = time.perf_counter() - t_observed
        e.timings["between"] = between_s
        e.timings["total"] = time.perf_counter() - t0 + suggest_s + between_s
        self.store_writer.later(self.store.update_timings, self.run_id, e.idx, dict(e.timings))
        self._track(e)
        self.last_x = dict(x)
        msg = clip(f"run {self.run_id}: {self._progress(kind)}, objective {m.objective:.6g}, "
                   f"{self._best_text()}{self._violated_note(held)}")
        self.samples.append(Sample.of(e, [v.name for v in cfg.variables], self.best_y, self._best_list(),
                                      [self.violations[c.name] for c in cfg.constraints], self.n_infeasible, msg))
        self.report(
            step=self.step, obj=m.objective, obj_best=nan_if_none(self.best_y),
            var_values=[x[v.name] for v in cfg.variables], var_best=self._best_list(),
            prior_w=nan_if_none(st.prior_w), prior_r=nan_if_none(st.prior_r), prior_mae=nan_if_none(st.prior_mae),
            step_time=suggest_s if kind == "step" else math.nan,
            eval=len(self.evaluations),
            samples=tuple(self.samples),
            msg=msg,
            con_values=[nan_if_none(values[c.name]) for c in cfg.constraints],
            con_prior_w=[c.prior_w for c in st.constraints],
            con_violations=[float(self.violations[c.name]) for c in cfg.constraints], violations=self.n_infeasible,
        )
        log.debug("evaluation timings", run_id=self.run_id, idx=e.idx, timings=e.timings)
        if moved is not None:  # stored and shown, not observed: the run ends (fault, restore)
            raise moved
        self._check_critical(values, held)  # shown and stored first; no recalibration on a violated machine
        every = cfg.prior.recalibrate_every
        if every and self.plan.prior_model is not None and observed and self.n_observed % every == 0:
            self._recalibrate()
        self.t_end = time.perf_counter()

    def _moved_under_the_run(self) -> SetpointChanged | None:
        """Whether a setpoint no longer holds what was written (or its readback disagrees) after a
        measurement: then the measurement is not of the setting it would be stored at."""
        try:
            self.guard.check_held(self.cfg.variables)
        except SetpointChanged as err:
            log.error("setpoint changed under the run", run_id=self.run_id, error=str(err))
            return err
        return None

    def _progress(self, kind: str) -> str:
        if kind == "initial":
            return f"initial {sum(e.kind == 'initial' for e in self.evaluations)}/{self.n_initial}"
        return f"step {self.step}/{self.cfg.steps}"

    def _track(self, e: Evaluation) -> None:
        self.evaluations.append(e)
        for name, ok in e.held.items():
            self.violations[name] = self.violations.get(name, 0) + (not ok)
        self.n_infeasible += not e.feasible
        if e.objective is None or not e.observed:
            return
        self.n_observed += 1
        if e.feasible and self.cfg.objective.better(e.objective, self.best_y):  # best seen: feasible points only
            self.best_x, self.best_y = dict(e.x), e.objective

    def _best_list(self) -> list[float]:
        return [] if self.best_x is None else [self.best_x[v.name] for v in self.cfg.variables]

    def _recalibrate(self) -> None:
        """Online recalibration: refit the prior's calibration on this run's data, swap the prior."""
        assert self.plan.prior_model is not None
        try:
            prior, constraint_priors, report = self.recalibrator.wait(
                self.signals.abort.is_set, wiring.recalibrate, self.cfg, self.plan.prior_model, self.evaluations
            )
        except (ValueError, RuntimeError) as err:  # too few points, a failed fit: keep the prior as it was
            log.warning("recalibration failed; prior unchanged", run_id=self.run_id, error=str(err))
            return
        self.engine.set_prior(prior, constraint_priors)
        log.info("prior recalibrated", run_id=self.run_id, n=report.n_samples, loss_before=report.loss_before,
                 loss_after=report.loss_after, seconds=report.seconds)
        self.report(msg=f"run {self.run_id}: prior recalibrated on {report.n_samples} points "
                        f"(loss {report.loss_before:.3g} → {report.loss_after:.3g})")

    def _constraint_values(self, m: Measurement) -> dict[str, float | None]:
        """Each constraint's value on the measurement's shot means; None where it is not finite."""
        out: dict[str, float | None] = {}
        for c, expression in zip(self.cfg.constraints, self.constraint_expressions):
            try:
                v = float(expression({a: m.values[pv] for a, pv in c.aliases.items()}))
            except (ArithmeticError, ValueError):
                v = math.nan
            out[c.name] = v if math.isfinite(v) else None
        return out

    def _check_critical(self, values: Mapping[str, float | None], held: Mapping[str, bool]) -> None:
        """After the evaluation is stored: a critical constraint that did not hold ends the run (as an abort
        condition does: the fault path, which restores the snapshot)."""
        broken = [c for c in self.cfg.constraints if c.critical and not held[c.name]]
        if broken:
            raise CriticalConstraintViolated(
                "critical constraint " + "; ".join(c.describe(values[c.name]) for c in broken)
            )

    def _best_text(self) -> str:
        """The best seen for MSG; only feasible points count, so there may be none yet."""
        return "no feasible point" if self.best_y is None else f"best {self.best_y:.6g}"

    def _violated_note(self, held: Mapping[str, bool]) -> str:
        broken = [n for n, ok in held.items() if not ok]
        return f"; violated: {listed(broken)}" if broken else ""

    def _check_abort_conditions(self, m: Measurement) -> None:
        for a in self.cfg.abort:
            v = m.values[self.cfg.objective.pvs.get(a.channel, a.channel)]
            if (a.below is not None and v < a.below) or (a.above is not None and v > a.above):
                raise AbortConditionMet(
                    f"abort condition: {a.channel} = {v:.6g} (limits below {a.below}, above {a.above})"
                )

    # --- the end ----------------------------------------------------------------------------------

    def _finish(self) -> None:
        """The end action of a run that was done or stopped (ABORT during it still restores the snapshot)."""
        if self.cfg.end_action == "set_best" and self.best_x is not None:
            self.report(msg=f"run {self.run_id}: setting the best point")
            best = {v.setpoint_pv: self.best_x[v.name] for v in self.cfg.variables}
            self.guard.move(best, "end action: set best", self._settle)
            self._end("stopped" if self.signals.stop.is_set() else "done", None, end="best point set")
        else:
            self._end("stopped" if self.signals.stop.is_set() else "done", None)

    def _end(self, how: str, err: Exception | None, end: str | None = None) -> None:
        """Put the machine back (unless the best point was just set), then tell and record how the run ended.

        `how`: done | stopped | aborted | fault. The store is written last, after the restore, and waited
        for at most RECORD_WAIT_S: the machine never waits for the store.
        """
        reason = None if err is None else f"FAULT: {type(err).__name__}: {err}"
        if end is None:
            # RESTORING until the machine is back (or the restore gave up): FAULT only once it has ended
            self.report(state="RESTORING", msg=ending(reason or f"run {self.run_id} {how}", "restoring the snapshot"))
            failed = self._restore("end action: restore" if how in ("done", "stopped") else f"{how}: restore snapshot")
            if failed is not None:
                self.report(unrestored=self.run_id)  # at once, not at the next start: the machine is off its snapshot
                if reason is None:  # an abort or an end action that could not restore
                    reason = f"FAULT: {how}, then the restore failed"
            end = "snapshot restored" if failed is None else f"snapshot NOT restored ({failed}); use RESTORE"
        else:
            failed = None
        if reason is not None:
            head, state, status = reason, "FAULT", "fault"
            log.error("fault", run_id=self.run_id, reason=reason, restored=failed is None)
        elif how == "aborted":
            head, state, status = f"run {self.run_id} aborted at step {self.step}", "IDLE", "aborted"
        else:
            head = f"run {self.run_id} {how} after {self.step} steps: {self._best_text()}"
            state, status = "DONE", how
            log.info("run finished", run_id=self.run_id, status=how, best=self.best_y)
        msg = ending(head, end)
        restore = None if self.plan.dry_run else ("failed" if failed else "done")
        recorded = self._record(state, status, (head, end), restore)
        # The final state once the store holds the outcome (a client reading the store then finds it), but
        # never held up for long by a slow store: the machine is already back.
        concurrent.futures.wait([recorded], timeout=RECORD_WAIT_S)
        if not (recorded.done() and recorded.exception()):  # a failed record reports itself
            self.report(state=state, msg=msg)

    def _record(
        self, state: str, status: str, parts: tuple[str, str], restore: str | None
    ) -> concurrent.futures.Future:
        """The outcome (MSG's head and end) into the store, in the background; if the store cannot take it,
        MSG says so and the store's fallback file keeps it for the next start."""
        msg = ending(*parts)

        def record() -> None:
            self.store.set_status(self.run_id, status, msg, ended=True)
            if restore is not None:
                self.store.set_restore(self.run_id, restore)

        def unwritable(err: BaseException) -> None:
            self.report(state=state, msg=ending(*parts, f"the store could not record it: {type(err).__name__}"))
            log.error("outcome not recorded in the store", run_id=self.run_id, error=f"{type(err).__name__}: {err}")
            try:
                self.store.keep_for_later(self.run_id, outcome={"status": status, "message": msg, "restore": restore})
            except OSError as again:
                log.error("outcome kept nowhere but this log", run_id=self.run_id, status=status, message=msg,
                          restore=restore, error=str(again))

        return self.store_writer.later(record, on_error=unwritable)

    def _restore(self, reason: str) -> str | None:
        """Restore the snapshot, retrying on any error while the machine does not answer, until
        restore_timeout; None on success, else the last error. `reason` goes with every write."""
        deadline = time.monotonic() + self.cfg.restore_timeout
        while True:
            try:
                self.guard.restore(self.plan.snapshot, reason, lambda: self._settle(cancellable=False))
                log.info("snapshot restored", run_id=self.run_id)
                return None
            except Exception as err:  # noqa: BLE001 - whatever failed, try again while there is time
                if time.monotonic() > deadline or self.signals.closing.is_set():
                    return f"{type(err).__name__}: {err}"
                log.warning("restore failed, retrying", run_id=self.run_id, error=str(err))
                time.sleep(1.0)


def restore_stored_run(
    cfg: RunConfig, run_id: str, guard: Guard, store: RunStore, store_writer: Worker, report: Report
) -> None:
    """RESTORE: write a stored run's snapshot back, from wherever the machine is now."""
    with structlog.contextvars.bound_contextvars(run_id=run_id):
        _restore_stored_run(cfg, run_id, guard, store, store_writer, report)


def _restore_stored_run(
    cfg: RunConfig, run_id: str, guard: Guard, store: RunStore, store_writer: Worker, report: Report
) -> None:
    snapshot = store.snapshot(run_id)
    s = cfg.settle
    try:
        guard.restore(snapshot, f"RESTORE of run {run_id}", lambda: guard.settle(cfg.variables, s.timeout, s.poll))
    except Exception as err:  # noqa: BLE001
        report(state="FAULT", run_id=run_id, unrestored=run_id,
               msg=clip(f"RESTORE of run {run_id} failed: {type(err).__name__}: {err}"))
        return
    msg = f"run {run_id}: snapshot restored"
    report(state="IDLE", run_id=run_id, msg=msg, unrestored="")

    def unwritable(err: BaseException) -> None:
        report(msg=clip(f"{msg}; the store could not record it: {type(err).__name__}: {err}"))

    note = f"snapshot restored by an operator at {time.strftime('%H:%M:%S')}"
    store_writer.later(store.set_status, run_id, "restored", note, True, on_error=unwritable)
    store_writer.later(store.set_restore, run_id, "done", on_error=unwritable)


def _never() -> bool:
    return False


def _fit_drive_limits(cfg: RunConfig, guard: Guard) -> tuple[RunConfig, list[str]]:
    """The run's box inside each setpoint's drive limits (DRVL/DRVH, read from the machine): a box that
    leaves them is refused, naming the variables, or with `drive_limits: clip` narrowed to them (logged,
    and the guard narrowed alike), so that the optimizer never proposes a write the IOC would refuse.
    Returns the config to run and the names of the variables clipped."""
    limits = guard.drive_limits(cfg.setpoints)
    fitted, outside = [], []
    for v in cfg.variables:
        lim = limits.get(v.setpoint_pv)
        if lim is None or lim[0] <= v.low <= v.high <= lim[1]:
            fitted.append(v)
            continue
        outside.append(f"{v.name} [{v.low:.9g}, {v.high:.9g}] leaves [{lim[0]:.9g}, {lim[1]:.9g}]")
        low, high = max(v.low, lim[0]), min(v.high, lim[1])
        if cfg.drive_limits == "clip" and low > high:
            raise ConfigError(f"{v.name}: bounds [{v.low:.9g}, {v.high:.9g}] lie outside its drive limits "
                              f"[{lim[0]:.9g}, {lim[1]:.9g}]; nothing to clip to")
        fitted.append(v.model_copy(update={"low": low, "high": high}))
    if not outside:
        return cfg, []
    if cfg.drive_limits == "refuse":
        what, fix = "variables outside their setpoints' drive limits", "(narrow the bounds, or set drive_limits: clip)"
        raise ConfigError(f"{what}: {'; '.join(outside)} {fix}", brief=f"{what}: {listed(outside, 2, '; ')} {fix}")
    log.warning("bounds clipped to the drive limits", config=cfg.name, variables=outside)
    clipped = cfg.with_variables(fitted)
    guard.narrow(clipped.variables)
    return clipped, [v.name for v, f in zip(cfg.variables, fitted) if v is not f]


def _check_connected(cfg: RunConfig, guard: Guard) -> None:
    names = [v.readback_pv for v in cfg.variables] + list(cfg.objective.pvs.values())
    names += [a.channel for a in cfg.abort if a.channel not in cfg.objective.pvs]
    names = list(dict.fromkeys([*names, *(pv for c in cfg.constraints for pv in c.aliases.values())]))
    r = guard.read(names)
    bad = [n for n in names if not r[n].connected]
    if bad:
        raise MachineFault(f"cannot connect to {listed(bad)}")


def _check_write_access(cfg: RunConfig, guard: Guard) -> None:
    denied = [pv for pv, ok in guard.write_access(cfg.setpoints).items() if not ok]
    if denied:
        raise MachineFault(f"no write access to {listed(denied)}")


def _check_ramps(cfg: RunConfig, guard: Guard, current: Mapping[str, float], points: list[dict[str, float]]) -> None:
    """Every initial point must be reachable in at most the guard's ramp length (from outside the box too)."""
    here = dict(current)
    for point in points:
        target = {v.setpoint_pv: point[v.name] for v in cfg.variables}
        guard.check(target, None)
        n = guard.ramp_length(here, target)
        if n > guard.max_ramp:
            raise MachineFault(f"an initial point needs {n} writes at the allowed max travel (more than "
                               f"{guard.max_ramp}): start nearer to the box, or raise max_travel")
        here = target


def _observed_inside(cfg: RunConfig, done: Sequence[Evaluation]) -> list[Observation]:
    """The stored observations the engine may use: those inside the (maybe tightened) bounds, with every
    constraint's value (x, y, constraint values)."""
    out: list[Observation] = []
    names = [c.name for c in cfg.constraints]
    for e in done:
        if e.observed and e.objective is not None:
            try:
                cfg.problem.point(e.x)
            except ValueError:
                continue
            values = {n: e.constraints.get(n) for n in names}
            if any(v is None for v in values.values()):
                continue
            out.append((e.x, e.objective, {n: float(v) for n, v in values.items() if v is not None}))
    return out

