"""The run loop: one worker thread that owns the machine, the engine and the store's writes.

The caproto event loop only calls `command` (a quick check under a lock) and reads `status`; all
machine and engine work happens in the worker, so a slow settle or GP fit never blocks the PVs.
pyepics is used from this one thread only.

States: IDLE → STARTING → RUNNING → (STOPPING →) DONE; ABORT → RESTORING → IDLE; any fault → FAULT
(the snapshot is restored in the background, retried until the machine answers). After a restart
the daemon is IDLE; RESUME continues a stored run, RESTORE puts back a stored run's snapshot.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service.config import ConfigError, RunConfig
from service.daemon import build
from service.expression import Expression
from service.logs import get_logger
from service.machine import Cancelled, Guard, Machine, MachineFault, Measurement
from service.store import Evaluation, RunStore

log = get_logger("heron.daemon")

STATES = ("IDLE", "STARTING", "RUNNING", "STOPPING", "RESTORING", "DONE", "FAULT")
COMMANDS = ("NONE", "START", "STOP", "ABORT", "RESUME", "RESTORE")


class AbortConditionMet(MachineFault):
    """A configured abort condition (e.g. beam lost) fired."""


@dataclass
class Status:
    state: str = "IDLE"
    msg: str = "idle"
    cmd_seq: int = 0
    step: int = 0
    max_steps: int = 0
    obj: float = math.nan
    obj_best: float = math.nan
    var_names: list[str] = field(default_factory=list)
    var_values: list[float] = field(default_factory=list)
    var_best: list[float] = field(default_factory=list)
    var_initial: list[float] = field(default_factory=list)
    prior_w: float = math.nan
    prior_r: float = math.nan
    prior_mae: float = math.nan
    step_time: float = math.nan
    run_id: str = ""
    dry_run: bool = False


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


class Runner:
    def __init__(self, store: RunStore, configs: Path, machine_factory: Callable[[], Machine], *, dry_run: bool = False):
        self.store = store
        self.configs = Path(configs)
        self._new_machine = machine_factory  # called only inside Guard(...): no raw machine is kept
        self._lock = threading.Lock()
        self._status = Status(dry_run=dry_run)
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._busy = False
        self._stop = threading.Event()
        self._abort = threading.Event()
        self._closing = threading.Event()
        self._run_id: str | None = None
        self._thread = threading.Thread(target=self._work, name="heron-run", daemon=True)
        interrupted = store.mark_interrupted()
        if interrupted:
            self._set(msg=f"idle; interrupted run {interrupted[-1]} can be RESUMEd or RESTOREd")
            log.warning("interrupted runs found", runs=interrupted)

    # --- called from the event loop ------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def status(self) -> Status:
        with self._lock:
            return dataclasses.replace(self._status)

    def command(self, cmd: str, config: str = "", target_run: str = "") -> tuple[bool, str]:
        """Accept or refuse an operator command; a refusal's reason goes to MSG."""
        with self._lock:
            state = self._status.state
            why, job = self._check(cmd, state, config, target_run)
            if why is not None:
                self._status.msg = f"{cmd} refused: {why}"
                log.warning("command refused", cmd=cmd, state=state, reason=why)
                return False, self._status.msg
            self._status.cmd_seq += 1
            log.info("command", cmd=cmd, state=state, config=config, target_run=target_run)
            if cmd == "STOP":
                self._stop.set()
                self._status.state, self._status.msg = "STOPPING", "stopping after the evaluation under way"
            elif cmd == "ABORT":
                self._abort.set()
                self._status.msg = "aborting: restoring the snapshot"
            else:
                self._busy = True
                self._stop.clear()
                self._abort.clear()
                self._status.state, self._status.msg = {
                    "START": ("STARTING", "starting"), "RESUME": ("STARTING", "resuming"), "RESTORE": ("RESTORING", "restoring"),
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
        self._closing.set()
        self._abort.set()
        self._jobs.put(None)
        self._thread.join(timeout)

    def _check(self, cmd: str, state: str, config: str, target_run: str) -> tuple[str | None, Callable[[], None] | None]:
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
                cfg = build.load_config(self.configs, config)
            except ConfigError as err:
                return str(err), None
            return None, lambda: self._guarded(cfg, dry, lambda: self._start(cfg, dry))
        try:
            record = self.store.run(target_run.strip() or None)
            cfg = _config_from_yaml(record.config_yaml)
        except (KeyError, ConfigError) as err:
            return str(err.args[0]), None
        if cmd == "RESTORE":
            return None, lambda: self._guarded(cfg, dry, lambda: self._restore_run(cfg, record.id))
        if record.status == "done":
            return f"run {record.id} is complete; START a new one", None
        return None, lambda: self._guarded(cfg, dry, lambda: self._start(cfg, dry, resume=record.id))

    # --- the worker ----------------------------------------------------------------------------

    def _set(self, **changes) -> None:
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
            except Exception as err:  # noqa: BLE001 - the worker must survive any bug in a run
                log.exception("run failed")
                self._set(state="FAULT", msg=f"FAULT: internal error: {err}"[:255])
            finally:
                with self._lock:
                    self._busy = False

    def _guarded(self, cfg: RunConfig, dry_run: bool, body: Callable[[], None]) -> None:
        """Run `body` with `self._guard`, the only machine object the runner ever holds."""
        self._run_id = None
        self._guard = Guard(self._new_machine(), build.limits_of(cfg), dry_run=dry_run, journal=self._journal)
        try:
            body()
        finally:
            self._guard.close()
            del self._guard

    def _journal(self, records) -> None:
        if self._run_id is not None:
            self.store.log_writes(self._run_id, records)

    def _start(self, cfg: RunConfig, dry_run: bool, resume: str | None = None) -> None:
        guard = self._guard
        names = [v.name for v in cfg.variables]
        try:  # everything that can fail before the first write: a failure here refuses the start
            current_sp = guard.snapshot(cfg.setpoints)
            self._check_connected(cfg)
            prior_model = build.load_prior_model(cfg)
            done = self.store.evaluations(resume) if resume else []
            pairs = [(e.x, e.objective) for e in done if e.observed and e.objective is not None]
            engine = build.engine_of(cfg, prior_model, pairs)
        except Exception as err:  # noqa: BLE001
            log.exception("start refused")
            self._set(state="IDLE", msg=f"start refused: {err}; nothing was written"[:255])
            return
        current = {v.name: current_sp[v.setpoint_pv] for v in cfg.variables}
        if resume is None:
            run_id = self.store.create_run(cfg.name, cfg.to_yaml(), cfg.objective.direction, dry_run)
            self.store.save_snapshot(run_id, current_sp)
            snapshot_sp = current_sp
        else:
            run_id = resume
            snapshot_sp = self.store.snapshot(run_id)
            guard.allow(snapshot_sp)
            self.store.set_status(run_id, "running", "resumed")
        self._run_id = run_id
        ctx = _RunContext(cfg, run_id, snapshot_sp, engine, dry_run)
        ctx.prior_model = prior_model
        ctx.idx = len(done)
        ctx.step = max((e.step for e in done), default=0)
        for e in done:
            ctx.track(e)
        self._set(
            state="STOPPING" if self._stop.is_set() else "RUNNING", run_id=run_id, step=ctx.step, max_steps=cfg.steps, var_names=names,
            var_initial=[snapshot_sp[v.setpoint_pv] for v in cfg.variables], var_values=[current[n] for n in names],
            obj=math.nan, obj_best=_nan(ctx.best_y), var_best=ctx.best_list(), prior_w=math.nan, prior_r=math.nan,
            prior_mae=math.nan, step_time=math.nan,
            msg=f"run {run_id}: {'resumed' if resume else 'started'} ({cfg.name}{', dry run' if dry_run else ''})",
        )
        log.info("run", run_id=run_id, config=cfg.name, resumed=bool(resume), dry_run=dry_run)
        try:
            if not done:
                for point in self._initial_points(cfg, current):
                    self._between_steps()
                    self._evaluate(ctx, point, "initial", move=point is not current)
            while ctx.step < cfg.steps:
                self._between_steps()
                t0 = time.perf_counter()
                x = _onto_bounds(cfg, ctx.engine.suggest(None if ctx.engine.state.n_observations else current))
                ctx.step += 1
                self._evaluate(ctx, x, "step", suggest_s=time.perf_counter() - t0, between_s=t0 - ctx.t_end)
        except _Stop:
            pass
        except Cancelled:
            self._restore_after(ctx, "aborted")
            return
        except Exception as err:  # noqa: BLE001 - a fault of any kind leaves the machine restored
            log.exception("fault", run_id=run_id)
            self._fault(ctx, err)
            return
        self._finish(ctx)

    def _between_steps(self) -> None:
        if self._abort.is_set():
            raise Cancelled("abort")
        if self._stop.is_set():
            raise _Stop

    def _check_connected(self, cfg: RunConfig) -> None:
        names = [v.readback_pv for v in cfg.variables] + list(cfg.objective.pvs.values()) + [a.channel for a in cfg.abort if a.channel not in cfg.objective.pvs]
        r = self._guard.read(names)
        bad = [n for n in names if not r[n].connected]
        if bad:
            raise MachineFault(f"cannot connect to {', '.join(bad[:5])}")

    def _initial_points(self, cfg: RunConfig, current: dict[str, float]) -> list[dict[str, float]]:
        ini = cfg.initial
        if ini.kind == "current":
            return [current]
        if ini.kind == "fixed":
            return [dict(p) for p in ini.points]
        rng = np.random.default_rng(ini.seed)
        box = {v.name: (ini.box or {}).get(v.name, (v.low, v.high)) for v in cfg.variables}
        return [{n: float(rng.uniform(lo, hi)) for n, (lo, hi) in box.items()} for _ in range(ini.n)]

    def _settle(self, cfg: RunConfig, cancellable: bool = True) -> float:
        """Wait for the readbacks; ABORT interrupts it, except while restoring (`cancellable` False)."""
        cancelled = self._abort.is_set if cancellable else (lambda: False)
        return self._guard.settle(build.actuators_of(cfg), cfg.settle.timeout, cfg.settle.poll, cancelled=cancelled)

    def _evaluate(
        self, ctx: "_RunContext", x: Mapping[str, float], kind: str, suggest_s: float = 0.0, move: bool = True,
        between_s: float = 0.0,
    ) -> None:
        """Move to x, settle, measure, observe, store. `between_s`: bookkeeping since the last one."""
        cfg, guard = ctx.cfg, self._guard
        t0 = time.perf_counter()
        settle_s = 0.0

        def settle() -> None:
            nonlocal settle_s
            settle_s += self._settle(cfg)

        if move:
            guard.move({v.setpoint_pv: x[v.name] for v in cfg.variables}, f"{kind} {ctx.step}" if kind == "step" else "initial point", settle)
        if cfg.settle.delay:
            time.sleep(cfg.settle.delay)
            settle_s += cfg.settle.delay
        t_moved = time.perf_counter()
        m = guard.measure_objective(
            ctx.expression, cfg.objective.pvs, cfg.objective.shots, watch=ctx.watch,
            max_retries=cfg.objective.max_retries, shot_interval=cfg.objective.shot_interval, cancelled=self._abort.is_set,
        )
        t_measured = time.perf_counter()
        self._check_abort_conditions(cfg, m)
        try:
            prediction = ctx.engine.prior_prediction(x)
        except ValueError:  # x outside the problem (a start outside the bounds)
            prediction = None
        observed, flags = not ctx.dry_run, list(m.flags)
        if observed:
            try:
                ctx.engine.observe(x, m.objective)
            except ValueError as err:  # e.g. the machine started outside the bounds
                observed = False
                flags.append(f"not observed: {err}")
        t_observed = time.perf_counter()
        st = ctx.engine.state
        e = Evaluation(
            idx=ctx.idx, step=ctx.step, kind=kind, x=dict(x), objective=m.objective, observed=observed,
            readbacks={v.name: m.values[v.readback_pv] for v in cfg.variables},
            channel_values={n: m.values[n] for n in ctx.channels}, severity=m.severity, flags=flags,
            prior_prediction=prediction, prior_w=st.prior_w, prior_r=st.prior_r, prior_mae=st.prior_mae,
            timings={"suggest": suggest_s, "write": t_moved - t0 - settle_s, "settle": settle_s,
                     "measure": t_measured - t_moved, "observe": t_observed - t_measured},
        )
        self.store.add_evaluation(ctx.run_id, e)
        e.timings["store"] = time.perf_counter() - t_observed
        e.timings["between"] = between_s
        e.timings["total"] = time.perf_counter() - t0 + suggest_s + between_s
        self.store.update_timings(ctx.run_id, e.idx, e.timings)
        ctx.idx += 1
        ctx.track(e)
        every = cfg.prior.recalibrate_every
        if every and ctx.prior_model is not None and observed and ctx.n_observed % every == 0:
            self._recalibrate(ctx)
        self._set(
            step=ctx.step, obj=m.objective, obj_best=_nan(ctx.best_y), var_values=[x[v.name] for v in cfg.variables],
            var_best=ctx.best_list(), prior_w=_nan(st.prior_w), prior_r=_nan(st.prior_r), prior_mae=_nan(st.prior_mae),
            step_time=suggest_s if kind == "step" else math.nan,
            msg=f"run {ctx.run_id}: {kind} {ctx.step}/{cfg.steps}, objective {m.objective:.6g}, best {_nan(ctx.best_y):.6g}",
        )
        log.info("evaluation", run_id=ctx.run_id, idx=e.idx, step=ctx.step, objective=m.objective, observed=observed,
                 prior_w=st.prior_w, prior_r=st.prior_r, timings=e.timings)
        ctx.t_end = time.perf_counter()

    def _recalibrate(self, ctx: "_RunContext") -> None:
        """Online recalibration: refit the prior's calibration on this run's data, swap the prior."""
        try:
            prior, report = build.recalibrate(ctx.cfg, ctx.prior_model, ctx.evaluations)
        except (ValueError, RuntimeError) as err:  # too few points, a failed fit: keep the prior as it was
            log.warning("recalibration failed; prior unchanged", run_id=ctx.run_id, error=str(err))
            return
        ctx.engine.set_prior(prior)
        log.info("prior recalibrated", run_id=ctx.run_id, n=report.n_samples, loss_before=report.loss_before,
                 loss_after=report.loss_after, seconds=report.seconds)
        self._set(msg=f"run {ctx.run_id}: prior recalibrated on {report.n_samples} points "
                      f"(loss {report.loss_before:.3g} → {report.loss_after:.3g})")

    def _check_abort_conditions(self, cfg: RunConfig, m: Measurement) -> None:
        for a in cfg.abort:
            pv = cfg.objective.pvs.get(a.channel, a.channel)
            v = m.values[pv]
            if (a.below is not None and v < a.below) or (a.above is not None and v > a.above):
                raise AbortConditionMet(f"abort condition: {a.channel} = {v:.6g} (limits below {a.below}, above {a.above})")

    def _finish(self, ctx: "_RunContext") -> None:
        cfg = ctx.cfg
        stopped = self._stop.is_set()
        try:
            if cfg.end_action == "set_best" and ctx.best_x is not None:
                self._set(msg=f"run {ctx.run_id}: setting the best point")
                self._guard.move({v.setpoint_pv: ctx.best_x[v.name] for v in cfg.variables}, "end action: set best", lambda: self._settle(cfg))
                end = "best point set"
            else:
                self._set(state="RESTORING", msg=f"run {ctx.run_id}: restoring the snapshot")
                self._guard.move(ctx.snapshot, "end action: restore", lambda: self._settle(cfg))
                end = "snapshot restored"
        except Cancelled:
            self._restore_after(ctx, "aborted")
            return
        except Exception as err:  # noqa: BLE001
            self._fault(ctx, err)
            return
        what = "stopped" if stopped else "done"
        msg = f"run {ctx.run_id} {what} after {ctx.step} steps: best {_nan(ctx.best_y):.6g}; {end}"
        self.store.set_status(ctx.run_id, what, msg, ended=True)
        self._set(state="DONE", msg=msg)
        log.info("run finished", run_id=ctx.run_id, status=what, best=ctx.best_y)

    def _restore_after(self, ctx: "_RunContext", why: str) -> None:
        self._set(state="RESTORING", msg=f"run {ctx.run_id} {why}: restoring the snapshot")
        try:
            self._guard.move(ctx.snapshot, f"{why}: restore snapshot", lambda: self._settle(ctx.cfg, cancellable=False))
        except Exception as err:  # noqa: BLE001
            self._fault(ctx, err, prefix=f"{why}, then ")
            return
        msg = f"run {ctx.run_id} {why} at step {ctx.step}; snapshot restored"
        self.store.set_status(ctx.run_id, why, msg, ended=True)
        self._set(state="IDLE", msg=msg)

    def _fault(self, ctx: "_RunContext", err: Exception, prefix: str = "") -> None:
        reason = f"FAULT: {prefix}{type(err).__name__}: {err}"
        self.store.set_status(ctx.run_id, "fault", reason[:500], ended=True)
        self._set(state="FAULT", msg=f"{reason}; restoring the snapshot"[:255])
        log.error("fault", run_id=ctx.run_id, reason=reason)
        restored = self._restore_retrying(ctx.cfg, ctx.snapshot)
        tail = "snapshot restored" if restored is None else f"snapshot NOT restored ({restored}); use RESTORE"
        self.store.set_status(ctx.run_id, "fault", f"{reason}; {tail}"[:500])
        self._set(msg=f"{reason[:200]}; {tail}"[:255])

    def _restore_retrying(self, cfg: RunConfig, snapshot: Mapping[str, float]) -> str | None:
        """Restore, retrying while the machine does not answer; None on success, else the last error."""
        deadline = time.monotonic() + cfg.restore_timeout
        while True:
            try:
                self._guard.move(snapshot, "fault: restore snapshot", lambda: self._settle(cfg, cancellable=False))
                log.info("snapshot restored")
                return None
            except MachineFault as err:
                if time.monotonic() > deadline or self._closing.is_set():
                    return str(err)
                log.warning("restore failed, retrying", error=str(err))
                time.sleep(1.0)

    def _restore_run(self, cfg: RunConfig, run_id: str) -> None:
        snapshot = self.store.snapshot(run_id)
        self._run_id = run_id
        try:
            self._guard.snapshot(cfg.setpoints)
            self._guard.allow(snapshot)
            self._guard.move(snapshot, f"RESTORE of run {run_id}", lambda: self._settle(cfg))
        except Exception as err:  # noqa: BLE001
            self._set(state="FAULT", msg=f"RESTORE of run {run_id} failed: {err}"[:255])
            return
        self.store.set_status(run_id, "restored", f"snapshot restored by an operator at {time.strftime('%H:%M:%S')}", ended=True)
        self._set(state="IDLE", run_id=run_id, msg=f"run {run_id}: snapshot restored")


class _Stop(Exception):
    pass


def _onto_bounds(cfg: RunConfig, x: Mapping[str, float]) -> dict[str, float]:
    """Put a suggestion that is off its bounds by floating-point rounding back on them.

    Anything farther off is left as it is, for the guard to refuse: a bug above must not be hidden.
    """
    out = dict(x)
    for v in cfg.variables:
        slack = 1e-9 * max(v.high - v.low, abs(v.high), abs(v.low), 1e-300)
        if v.high < out[v.name] <= v.high + slack:
            out[v.name] = v.high
        elif v.low - slack <= out[v.name] < v.low:
            out[v.name] = v.low
    return out


class _RunContext:
    """What one run carries from step to step."""

    def __init__(self, cfg: RunConfig, run_id: str, snapshot: Mapping[str, float], engine, dry_run: bool):
        self.cfg, self.run_id, self.snapshot, self.engine, self.dry_run = cfg, run_id, dict(snapshot), engine, dry_run
        self.expression = Expression(cfg.objective.expression, cfg.objective.pvs)
        self.channels = list(dict.fromkeys([*cfg.objective.pvs.values(), *(cfg.objective.pvs.get(a.channel, a.channel) for a in cfg.abort)]))
        self.watch = [v.readback_pv for v in cfg.variables] + self.channels
        self.idx = 0
        self.step = 0
        self.t_end = time.perf_counter()  # when the last evaluation was done
        self.best_x: dict[str, float] | None = None
        self.best_y: float | None = None
        self.evaluations: list[Evaluation] = []
        self.n_observed = 0
        self.prior_model = None  # the machine model behind the prior, for online recalibration

    def track(self, e: Evaluation) -> None:
        self.evaluations.append(e)
        if e.objective is None or not e.observed:
            return
        self.n_observed += 1
        better = self.best_y is None or (e.objective > self.best_y if self.cfg.objective.direction == "maximize" else e.objective < self.best_y)
        if better:
            self.best_x, self.best_y = dict(e.x), e.objective

    def best_list(self) -> list[float]:
        return [] if self.best_x is None else [self.best_x[v.name] for v in self.cfg.variables]


def _config_from_yaml(text: str) -> RunConfig:
    """The config stored with a run (already validated once)."""
    import yaml
    from pydantic import ValidationError

    from service.config import describe

    try:
        return RunConfig.model_validate(yaml.safe_load(text))
    except ValidationError as err:
        raise ConfigError(f"stored config: {describe(err)}") from None
