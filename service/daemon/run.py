"""One run, from its first write to its end action: the loop of suggest → move → settle → measure →
observe → store, and what happens when it ends, is stopped, aborted or faults.

A `Run` is built whole by `Run.begin`, which does everything that can fail before the first write
(snapshot, connections, the prior, the engine); a failure there refuses the start and writes nothing.
Every machine write goes through the run's `Guard`. The run reports its progress through `report`,
the runner's status setter.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import structlog

from models.base import MachineModel
from service.config import RunConfig
from service.daemon import wiring
from service.daemon.samples import Sample
from service.engine import Engine
from service.expression import Expression
from service.machine import Cancelled, Guard, MachineFault, Measurement
from service.store import Evaluation, RunStore

log = structlog.get_logger(__name__)

Report = Callable[..., None]  # report(state=..., msg=..., step=...): the runner's status setter


class AbortConditionMet(MachineFault):
    """A configured abort condition (e.g. beam lost) fired."""


class StartRefused(Exception):
    """Something a run needs before its first write is missing; nothing was written."""


class Stopped(Exception):
    """STOP: finish the evaluation under way, then the end action."""


@dataclass(frozen=True)
class Signals:
    """What the runner tells a run while it works."""

    stop: threading.Event
    abort: threading.Event
    closing: threading.Event


def nan_if_none(v: float | None) -> float:
    return math.nan if v is None else float(v)


class Run:
    """One run's state; `execute` drives it to the end."""

    def __init__(
        self,
        cfg: RunConfig,
        run_id: str,
        guard: Guard,
        store: RunStore,
        engine: Engine,
        prior_model: MachineModel | None,
        snapshot: Mapping[str, float],
        start: Mapping[str, float],
        done: list[Evaluation],
        dry_run: bool,
        signals: Signals,
        report: Report,
        seed: wiring.Seed | None = None,
    ):
        self.cfg, self.run_id, self.guard, self.store, self.engine = cfg, run_id, guard, store, engine
        self.prior_model = prior_model  # the machine model behind the prior, for online recalibration
        self.snapshot, self.start, self.dry_run = dict(snapshot), dict(start), dry_run
        self.signals, self.report = signals, report
        self.seed = seed  # an earlier run's evaluations, the engine's data before this run's first
        self.samples: list[Sample] = []  # this session's evaluations, for the PVs' per-evaluation updates
        self.n_initial = 0
        self.expression = Expression(cfg.objective.expression or "", cfg.objective.pvs)
        abort_pvs = (cfg.objective.pvs.get(a.channel, a.channel) for a in cfg.abort)
        self.channels = list(dict.fromkeys([*cfg.objective.pvs.values(), *abort_pvs]))
        self.watch = [v.readback_pv for v in cfg.variables] + self.channels
        self.evaluations: list[Evaluation] = []
        self.best_x: dict[str, float] | None = None
        self.best_y: float | None = None
        self.n_observed = 0
        for e in done:
            self._track(e)
        self.step = max((e.step for e in done), default=0)
        self.t_end = time.perf_counter()  # when the last evaluation was done

    @classmethod
    def begin(
        cls, cfg: RunConfig, guard: Guard, store: RunStore, dry_run: bool, signals: Signals, report: Report,
        resume: str | None = None,
    ) -> Run:
        """Check and build everything before the first write, then create (or reopen) the run in the store.

        Raises StartRefused with the reason if anything is missing; nothing is then written anywhere.
        """
        try:
            cfg, seed = wiring.resolve_seed(cfg, store)
            current_sp = guard.snapshot(cfg.setpoints)
            _check_connected(cfg, guard)
            prior_model = wiring.load_prior_model(cfg)
            done = store.evaluations(resume) if resume else []
            pairs = [] if seed is None else list(seed.pairs)
            pairs += [(e.x, e.objective) for e in done if e.observed and e.objective is not None]
            engine = wiring.engine_of(cfg, prior_model, pairs)
        except Exception as err:
            log.exception("start refused")
            raise StartRefused(str(err)) from err
        current = {v.name: current_sp[v.setpoint_pv] for v in cfg.variables}
        if resume is None:
            note = "" if seed is None else seed.describe()
            run_id = store.create_run(cfg.name, cfg.to_yaml(), cfg.objective.direction, dry_run, message=note)
            store.save_snapshot(run_id, current_sp)
            snapshot = current_sp
        else:
            run_id, snapshot = resume, store.snapshot(resume)
            guard.allow(snapshot)
            store.set_status(run_id, "running", "resumed")
        return cls(
            cfg, run_id, guard, store, engine, prior_model, snapshot, current, done, dry_run, signals, report, seed
        )

    # --- the loop ---------------------------------------------------------------------------------

    def execute(self) -> None:
        """Initial points (for a new run), the steps, the end action; any fault restores the snapshot."""
        cfg = self.cfg
        names = [v.name for v in cfg.variables]
        resumed = bool(self.evaluations)
        points = [] if resumed else cfg.initial_points(self.start)
        self.n_initial = sum(e.kind == "initial" for e in self.evaluations) if resumed else len(points)
        seeded = "" if self.seed is None else f"; {self.seed.describe()}"
        self.report(
            state="STOPPING" if self.signals.stop.is_set() else "RUNNING",
            run_id=self.run_id,
            step=self.step,
            max_steps=cfg.steps,
            var_names=names,
            var_units=[v.unit for v in cfg.variables],
            var_low=[v.low for v in cfg.variables],
            var_high=[v.high for v in cfg.variables],
            obj_unit=cfg.objective.unit,
            eval=len(self.evaluations),
            n_eval=self.n_initial + cfg.steps,
            samples=(),
            var_initial=[self.snapshot[v.setpoint_pv] for v in cfg.variables],
            var_values=[self.start[n] for n in names],
            obj=math.nan,
            obj_best=nan_if_none(self.best_y),
            var_best=self._best_list(),
            prior_w=math.nan,
            prior_r=math.nan,
            prior_mae=math.nan,
            step_time=math.nan,
            msg=f"run {self.run_id}: {'resumed' if resumed else 'started'} "
            f"({cfg.name}{', dry run' if self.dry_run else ''}){seeded}",
        )
        log.info("run", run_id=self.run_id, config=cfg.name, resumed=resumed, dry_run=self.dry_run, seeded=seeded)
        try:
            if not resumed:
                for point in points:
                    self._between_steps()
                    self._evaluate(point, "initial", move=point != self.start)
            while self.step < cfg.steps:
                self._between_steps()
                t0 = time.perf_counter()
                x = self.engine.suggest(None if self.engine.state.n_observations else self.start)
                self.step += 1
                self._evaluate(x, "step", suggest_s=time.perf_counter() - t0, between_s=t0 - self.t_end)
        except Stopped:
            pass
        except Cancelled:
            self._restore_after("aborted")
            return
        except Exception as err:
            log.exception("fault", run_id=self.run_id)
            self._fault(err)
            return
        self._finish()

    def _between_steps(self) -> None:
        if self.signals.abort.is_set():
            raise Cancelled("abort")
        if self.signals.stop.is_set():
            raise Stopped

    def _settle(self, cancellable: bool = True) -> float:
        """Wait for the readbacks; ABORT interrupts it, except while restoring (`cancellable` False)."""
        cancelled = self.signals.abort.is_set if cancellable else (lambda: False)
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
            time.sleep(cfg.settle.delay)
            settle_s += cfg.settle.delay
        t_moved = time.perf_counter()
        o = cfg.objective
        m = guard.measure_objective(
            self.expression,
            o.pvs,
            o.shots,
            watch=self.watch,
            max_retries=o.max_retries,
            shot_interval=o.shot_interval,
            cancelled=self.signals.abort.is_set,
        )
        t_measured = time.perf_counter()
        self._check_abort_conditions(m)
        try:
            prediction = self.engine.prior_prediction(x)
        except ValueError:  # x outside the problem (a start outside the bounds)
            prediction = None
        observed, flags = not self.dry_run, list(m.flags)
        if observed:
            try:
                self.engine.observe(x, m.objective)
            except ValueError as err:  # e.g. the machine started outside the bounds
                observed = False
                flags.append(f"not observed: {err}")
        t_observed = time.perf_counter()
        st = self.engine.state
        e = Evaluation(
            idx=len(self.evaluations),
            step=self.step,
            kind=kind,
            x=dict(x),
            objective=m.objective,
            observed=observed,
            readbacks={v.name: m.values[v.readback_pv] for v in cfg.variables},
            channel_values={n: m.values[n] for n in self.channels},
            severity=m.severity,
            flags=flags,
            prior_prediction=prediction,
            prior_w=st.prior_w,
            prior_r=st.prior_r,
            prior_mae=st.prior_mae,
            timings={
                "suggest": suggest_s,
                "write": t_moved - t0 - settle_s,
                "settle": settle_s,
                "measure": t_measured - t_moved,
                "observe": t_observed - t_measured,
            },
        )
        self.store.add_evaluation(self.run_id, e)
        e.timings["store"] = time.perf_counter() - t_observed
        e.timings["between"] = between_s
        e.timings["total"] = time.perf_counter() - t0 + suggest_s + between_s
        self.store.update_timings(self.run_id, e.idx, e.timings)
        self._track(e)
        self.samples.append(Sample.of(e, [v.name for v in cfg.variables], self.best_y, self._best_list()))
        every = cfg.prior.recalibrate_every
        if every and self.prior_model is not None and observed and self.n_observed % every == 0:
            self._recalibrate()
        self.report(
            step=self.step,
            obj=m.objective,
            obj_best=nan_if_none(self.best_y),
            var_values=[x[v.name] for v in cfg.variables],
            var_best=self._best_list(),
            prior_w=nan_if_none(st.prior_w),
            prior_r=nan_if_none(st.prior_r),
            prior_mae=nan_if_none(st.prior_mae),
            step_time=suggest_s if kind == "step" else math.nan,
            eval=len(self.evaluations),
            samples=tuple(self.samples),
            msg=f"run {self.run_id}: {self._progress(kind)}, objective {m.objective:.6g}, "
            f"best {nan_if_none(self.best_y):.6g}",
        )
        log.info(
            "evaluation",
            run_id=self.run_id,
            idx=e.idx,
            step=self.step,
            objective=m.objective,
            observed=observed,
            prior_w=st.prior_w,
            prior_r=st.prior_r,
            timings=e.timings,
        )
        self.t_end = time.perf_counter()

    def _progress(self, kind: str) -> str:
        if kind == "initial":
            return f"initial {sum(e.kind == 'initial' for e in self.evaluations)}/{self.n_initial}"
        return f"step {self.step}/{self.cfg.steps}"

    def _track(self, e: Evaluation) -> None:
        self.evaluations.append(e)
        if e.objective is None or not e.observed:
            return
        self.n_observed += 1
        if self.cfg.objective.better(e.objective, self.best_y):
            self.best_x, self.best_y = dict(e.x), e.objective

    def _best_list(self) -> list[float]:
        return [] if self.best_x is None else [self.best_x[v.name] for v in self.cfg.variables]

    def _recalibrate(self) -> None:
        """Online recalibration: refit the prior's calibration on this run's data, swap the prior."""
        assert self.prior_model is not None
        try:
            prior, report = wiring.recalibrate(self.cfg, self.prior_model, self.evaluations)
        except (ValueError, RuntimeError) as err:  # too few points, a failed fit: keep the prior as it was
            log.warning("recalibration failed; prior unchanged", run_id=self.run_id, error=str(err))
            return
        self.engine.set_prior(prior)
        log.info(
            "prior recalibrated",
            run_id=self.run_id,
            n=report.n_samples,
            loss_before=report.loss_before,
            loss_after=report.loss_after,
            seconds=report.seconds,
        )
        self.report(
            msg=f"run {self.run_id}: prior recalibrated on {report.n_samples} points "
            f"(loss {report.loss_before:.3g} → {report.loss_after:.3g})"
        )

    def _check_abort_conditions(self, m: Measurement) -> None:
        for a in self.cfg.abort:
            v = m.values[self.cfg.objective.pvs.get(a.channel, a.channel)]
            if (a.below is not None and v < a.below) or (a.above is not None and v > a.above):
                raise AbortConditionMet(
                    f"abort condition: {a.channel} = {v:.6g} (limits below {a.below}, above {a.above})"
                )

    # --- the end ----------------------------------------------------------------------------------

    def _finish(self) -> None:
        stopped = self.signals.stop.is_set()
        try:
            if self.cfg.end_action == "set_best" and self.best_x is not None:
                self.report(msg=f"run {self.run_id}: setting the best point")
                best = {v.setpoint_pv: self.best_x[v.name] for v in self.cfg.variables}
                self.guard.move(best, "end action: set best", self._settle)
                end = "best point set"
            else:
                self.report(state="RESTORING", msg=f"run {self.run_id}: restoring the snapshot")
                self.guard.move(self.snapshot, "end action: restore", self._settle)
                end = "snapshot restored"
        except Cancelled:
            self._restore_after("aborted")
            return
        except Exception as err:  # noqa: BLE001
            self._fault(err)
            return
        what = "stopped" if stopped else "done"
        msg = f"run {self.run_id} {what} after {self.step} steps: best {nan_if_none(self.best_y):.6g}; {end}"
        self.store.set_status(self.run_id, what, msg, ended=True)
        self.report(state="DONE", msg=msg)
        log.info("run finished", run_id=self.run_id, status=what, best=self.best_y)

    def _restore_after(self, why: str) -> None:
        self.report(state="RESTORING", msg=f"run {self.run_id} {why}: restoring the snapshot")
        try:
            self.guard.move(self.snapshot, f"{why}: restore snapshot", lambda: self._settle(cancellable=False))
        except Exception as err:  # noqa: BLE001
            self._fault(err, prefix=f"{why}, then ")
            return
        msg = f"run {self.run_id} {why} at step {self.step}; snapshot restored"
        self.store.set_status(self.run_id, why, msg, ended=True)
        self.report(state="IDLE", msg=msg)

    def _fault(self, err: Exception, prefix: str = "") -> None:
        reason = f"FAULT: {prefix}{type(err).__name__}: {err}"
        self.store.set_status(self.run_id, "fault", reason[:500], ended=True)
        self.report(state="FAULT", msg=f"{reason}; restoring the snapshot"[:255])
        log.error("fault", run_id=self.run_id, reason=reason)
        restored = self._restore_retrying()
        tail = "snapshot restored" if restored is None else f"snapshot NOT restored ({restored}); use RESTORE"
        self.store.set_status(self.run_id, "fault", f"{reason}; {tail}"[:500])
        self.report(msg=f"{reason[:200]}; {tail}"[:255])

    def _restore_retrying(self) -> str | None:
        """Restore, retrying while the machine does not answer; None on success, else the last error."""
        deadline = time.monotonic() + self.cfg.restore_timeout
        while True:
            try:
                self.guard.move(self.snapshot, "fault: restore snapshot", lambda: self._settle(cancellable=False))
                log.info("snapshot restored")
                return None
            except MachineFault as err:
                if time.monotonic() > deadline or self.signals.closing.is_set():
                    return str(err)
                log.warning("restore failed, retrying", error=str(err))
                time.sleep(1.0)


def restore_stored_run(cfg: RunConfig, run_id: str, guard: Guard, store: RunStore, report: Report) -> None:
    """RESTORE: write a stored run's snapshot back (from wherever the machine is now)."""
    snapshot = store.snapshot(run_id)
    try:
        guard.snapshot(cfg.setpoints)
        guard.allow(snapshot)
        s = cfg.settle
        guard.move(snapshot, f"RESTORE of run {run_id}", lambda: guard.settle(cfg.variables, s.timeout, s.poll))
    except Exception as err:  # noqa: BLE001
        report(state="FAULT", msg=f"RESTORE of run {run_id} failed: {err}"[:255])
        return
    store.set_status(run_id, "restored", f"snapshot restored by an operator at {time.strftime('%H:%M:%S')}", ended=True)
    report(state="IDLE", run_id=run_id, msg=f"run {run_id}: snapshot restored")


def _check_connected(cfg: RunConfig, guard: Guard) -> None:
    names = [v.readback_pv for v in cfg.variables] + list(cfg.objective.pvs.values())
    names += [a.channel for a in cfg.abort if a.channel not in cfg.objective.pvs]
    r = guard.read(names)
    bad = [n for n in names if not r[n].connected]
    if bad:
        raise MachineFault(f"cannot connect to {', '.join(bad[:5])}")
