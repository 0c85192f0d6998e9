"""From a run config to the objects of a run: the config file itself, the prior model, the engine."""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog
import yaml

from service.config import RunConfig, is_model_path
from service.errors import ConfigError

log = structlog.get_logger(__name__)

if TYPE_CHECKING:  # torch and the engine: imported by the functions that use them
    from torch import nn

    from models.base import MachineModel
    from models.calibration import CalibrationReport
    from service.engine import Engine
    from service.problem import Observation
    from service.store import Evaluation, RunStore

CONFIG_SUFFIXES = (".yaml", ".yml")


def config_path(configs: Path, name: str) -> Path:
    """The file of config `name` (or `name.yaml`) inside the configs folder, nowhere else."""
    name = name.strip()
    if not name:
        raise ConfigError("CONFIG is empty: write the name of a run config first")
    if "/" in name or "\\" in name or name.startswith("."):
        raise ConfigError(f"CONFIG {name!r}: give a config name from the configs folder, not a path")
    path = configs / name
    if path.suffix not in CONFIG_SUFFIXES:
        path = next((p for p in (configs / (name + s) for s in CONFIG_SUFFIXES) if p.exists()), path)
    if not path.exists():
        known = config_names(configs)
        raise ConfigError(f"no run config {name!r} in the configs folder; known: {', '.join(known) or 'none'}")
    return path


@functools.cache  # CONFIGS is refreshed every second: one log line per file is enough
def _skip_undecodable(name: bytes) -> None:
    log.warning("config file skipped: its name is not UTF-8", file=name.decode(errors="replace"))


def config_names(configs: Path) -> list[str]:
    """The names START takes (file stems of the configs folder's YAML files), sorted."""
    try:
        files = [p for p in configs.iterdir() if p.suffix in CONFIG_SUFFIXES and not p.name.startswith(".")]
    except OSError:
        return []
    names = set()
    for p in files:
        try:
            p.stem.encode()  # a name that is not UTF-8 (os.fsdecode's surrogates) cannot go into CONFIGS
        except UnicodeEncodeError:
            _skip_undecodable(os.fsencode(p.name))
            continue
        names.add(p.stem)
    return sorted(names)


@dataclass(frozen=True)
class Seed:
    """Earlier evaluations as a new run's data (`initial: {kind: from_run | from_file}`): nothing is written
    for them."""

    source: str  # "run ID" or "file NAME"
    pairs: list[Observation]  # (x, y), or (x, y, constraint values) for a run with constraints
    dropped: int  # measured, but outside the current bounds
    unconstrained: int = 0  # measured without a value of each of this run's constraints

    def describe(self) -> str:
        """The seed in words, for the run's message: how many evaluations of what, and how many were dropped."""
        text = f"seeded with {len(self.pairs)} evaluations of {self.source}"
        text += f" ({self.dropped} outside the bounds dropped)" if self.dropped else ""
        return text + (f" ({self.unconstrained} without the constraints' values dropped)" if self.unconstrained else "")


def with_seed_run(cfg: RunConfig, run: str) -> RunConfig:
    """SEED_RUN: `cfg` seeded from `run` instead of its own initial points; unchanged when `run` is empty."""
    run = run.strip()
    return _from_run(cfg, run) if run else cfg


def _from_run(cfg: RunConfig, run: str) -> RunConfig:
    seeded = RunConfig.model_validate({**cfg.model_dump(), "initial": {"kind": "from_run", "run": run}})
    seeded._source = cfg.source
    return seeded


@dataclass(frozen=True)
class SeedSource:
    """An earlier run's or a file's measured evaluations, (x, y, constraint values), before the bounds
    choose among them: a START finds them first and keeps those inside the bounds as they are once the
    drive limits have clipped them (`inside`)."""

    source: str  # "run ID" or "file NAME"
    field: str  # the config field that named it, for messages
    measured: list[tuple[dict, float, dict]]

    def inside(self, cfg: RunConfig) -> Seed:
        """The measured evaluations inside `cfg`'s bounds with a value of every constraint, as engine data;
        ConfigError if there is none."""
        pairs: list[Observation] = []
        dropped = unconstrained = 0
        for x, y, constraints in self.measured:
            try:
                cfg.problem.point(x)
            except ValueError:
                dropped += 1
                continue
            values = {c.name: constraints.get(c.name) for c in cfg.constraints}
            if any(v is None for v in values.values()):
                unconstrained += 1  # the engine models every constraint at every point
                continue
            pairs.append((x, y, {n: float(v) for n, v in values.items() if v is not None}) if values else (x, y))
        if not pairs:
            without = f", {unconstrained} without every constraint's value" if unconstrained else ""
            raise ConfigError(
                f"{self.field}: {self.source} has no measured evaluation inside the bounds ({dropped} outside{without})"
            )
        return Seed(self.source, pairs, dropped, unconstrained)


def find_seed(cfg: RunConfig, store: RunStore) -> tuple[RunConfig, SeedSource | None]:
    """For `initial: from_run`, the config naming the earlier run by its full id, and that run's observed
    evaluations; for `from_file`, the file's. ConfigError if the run is unknown, tuned other variables or
    measured another objective (the bounds choose among them later: `SeedSource.inside`)."""
    if cfg.initial.kind == "from_file" and cfg.initial.file is not None:
        return cfg, _seed_from_file(cfg, cfg.beside(cfg.initial.file))
    if cfg.initial.kind != "from_run" or cfg.initial.run is None:
        return cfg, None
    try:
        earlier = store.run(cfg.initial.run)
    except KeyError as err:
        raise ConfigError(f"initial.run: {err.args[0]}") from None
    stored = yaml.safe_load(earlier.config_yaml)
    names = sorted(v["name"] for v in stored["variables"])
    if names != sorted(cfg.problem.names):
        raise ConfigError(f"initial.run: run {earlier.id} tuned other variables ({', '.join(names)})")
    o = stored["objective"]
    if (o.get("expression"), o.get("pvs")) != (cfg.objective.expression, cfg.objective.pvs):
        raise ConfigError(f"initial.run: run {earlier.id} measured another objective ({o.get('expression')})")
    measured = [(e.x, e.objective, e.constraints) for e in store.evaluations(earlier.id)
                if e.observed and e.objective is not None]  # not a dry run's or a failed measurement
    return _from_run(cfg, earlier.id), SeedSource(f"run {earlier.id}", "initial.run", measured)


def _seed_from_file(cfg: RunConfig, path: Path) -> SeedSource:
    """Xopt's or Badger's saved evaluations: columns named as the variables, the objective and the constraints."""
    from service.seed_file import number, read_rows

    rows, declared = read_rows(path)
    names = cfg.problem.names
    if declared is not None and sorted(declared) != sorted(names):
        raise ConfigError(f"initial.file: {path.name} tuned other variables ({', '.join(declared)})")
    columns = set(rows[0]) if rows else set()
    missing = [n for n in [*names, cfg.objective.name, *(c.name for c in cfg.constraints)] if n not in columns]
    if missing:
        raise ConfigError(f"initial.file: {path.name} has no column {missing[0]!r} (its columns: "
                          f"{', '.join(sorted(columns)) or 'none'})")
    measured = []
    for row in rows:
        x = {n: number(row[n]) for n in names}
        y = number(row[cfg.objective.name])
        if y is not None and all(v is not None for v in x.values()):
            measured.append((x, y, {c.name: number(row[c.name]) for c in cfg.constraints}))
    return SeedSource(f"file {path.name}", "initial.file", measured)


def resumed_config(stored: RunConfig, configs: Path, started_from: str) -> RunConfig:
    """The envelope a resumed run obeys: its stored config, tightened by the config file it was started
    from (`started_from`, the name START was given) as it is now: an operator may have narrowed the
    bounds or max_travel since, variable by variable.

    Raises ConfigError if that file is gone (nothing then says what the operator allows now), now names
    other variables, or leaves a variable no room.
    """
    try:
        path = config_path(configs, started_from)
    except ConfigError as err:
        raise ConfigError(f"the config file the run was started from, {started_from!r}, is gone from the configs "
                          "folder; put it back, RESTORE the run, or START a new one") from err
    current = RunConfig.from_yaml(path)
    now = {v.setpoint_pv: v for v in current.variables}
    if set(now) != set(stored.setpoints):
        raise ConfigError(f"{stored.name}: the config file now tunes other setpoints than the stored run; "
                          "START a new run")
    variables = []
    for v in stored.variables:
        c = now[v.setpoint_pv]
        low, high = max(v.low, c.low), min(v.high, c.high)
        if low > high:
            raise ConfigError(f"{stored.name}: variable {v.name}: the stored bounds [{v.low}, {v.high}] and the "
                              f"file's [{c.low}, {c.high}] do not overlap")
        travels = [t for t in (v.max_travel, c.max_travel) if t is not None]
        travel = min(travels) if travels else None
        variables.append(v.model_copy(update={"low": low, "high": high, "max_travel": travel}).model_dump())
    data = stored.model_dump()
    data["variables"] = variables
    return RunConfig.model_validate(data)


def load_prior_model(cfg: RunConfig, trusted_folders: Sequence[Path] = ()) -> MachineModel | None:
    """The machine model named by prior.model (and its calibration), or None for a constant prior.

    prior.model is a model YAML path (relative paths from the config's folder), `sim:NAME[:SPECIES]`
    for a machine's own simulator (see models.registry), or a shipped model's name. A lume-torch model
    of pickled files loads only if prior.trust is true AND every file lies under one of
    `trusted_folders` (the daemon's --trusted-models): a config alone can never make the daemon
    unpickle a file. Every failure is a ConfigError naming the field and the rule that refused.
    """
    name = cfg.prior.model
    if name is None:
        return None
    from models.io import UntrustedModelError, is_shipped, load_model, load_shipped, shipped_names

    is_path = is_model_path(name)
    path = cfg.beside(name)
    if is_path and not path.is_file():
        raise ConfigError(f"prior.model: no model file {path}")
    if not (is_path or name.startswith("sim:") or is_shipped(name)):
        raise ConfigError(
            f"prior.model: {name!r} is none of the shipped models ({', '.join(shipped_names())}), "
            "a model YAML path or sim:NAME[:SPECIES]"
        )
    try:
        if name.startswith("sim:"):
            from models.registry import simulator_of

            model = simulator_of(name)
        elif is_path:
            model = load_model(path, trust=cfg.prior.trust, trusted_folders=trusted_folders)
        else:
            model = load_shipped(name)
    except (UntrustedModelError, FileNotFoundError, KeyError, ValueError) as err:  # ModelFileError: a ValueError
        raise ConfigError(f"prior.model: {err.args[0] if err.args else err}") from None
    if cfg.prior.calibration:
        from models.calibration import CalibratedModel

        try:
            model = CalibratedModel.load(cfg.beside(cfg.prior.calibration), model)
        except (OSError, ValueError) as err:
            raise ConfigError(f"prior.calibration: {err}") from None
    return model


def constraint_priors(cfg: RunConfig, model: MachineModel | None) -> dict[str, nn.Module]:
    """The prior mean of each constraint that has one: the model's outputs through the constraint's expression."""
    from service.engine import ObjectivePrior

    if model is None:
        return {}
    return {
        c.name: ObjectivePrior(model, variable_names=[v.name for v in cfg.variables], constants=cfg.prior.constants,
                               aliases=c.prior_outputs, expression=c.source)
        for c in cfg.constraints
        if c.prior is not None
    }


def objective_prior(cfg: RunConfig, model: MachineModel) -> nn.Module:
    """The prior mean of the run's objective: the model's outputs through the objective's expression."""
    from service.engine import ObjectivePrior

    assert cfg.objective.expression is not None  # RunConfig requires it
    return ObjectivePrior(
        model,
        variable_names=[v.name for v in cfg.variables],
        constants=cfg.prior.constants,
        aliases=cfg.prior_outputs,
        expression=cfg.objective.expression,
    )


def engine_of(
    cfg: RunConfig, prior_model: MachineModel | None, evaluations: Sequence[Observation] = ()
) -> Engine:
    """A fresh engine, or one rebuilt from stored evaluations (resume)."""
    from service.engine import Engine, EngineSettings

    prior = None if prior_model is None else objective_prior(cfg, prior_model)
    kwargs: dict[str, Any] = dict(
        prior=prior, weight=cfg.prior.weight, acquisition=cfg.acquisition, seed=cfg.seed,
        settings=EngineSettings(prior_optimum_starts=cfg.prior.optimum_starts),
        constraint_priors=constraint_priors(cfg, prior_model),
        constraint_weights={c.name: c.prior.weight for c in cfg.constraints if c.prior is not None},
    )
    if evaluations:
        return Engine.from_evaluations(cfg.problem, evaluations, **kwargs)
    return Engine(cfg.problem, **kwargs)


def recalibrate(
    cfg: RunConfig, model: MachineModel, evaluations: Sequence[Evaluation]
) -> tuple[nn.Module, dict[str, nn.Module], CalibrationReport]:
    """Refit the prior's calibration from this run's evaluations; return (new objective prior, the constraints'
    new priors from the same calibrated model, report).

    The config's `prior.recalibrate_terms` are fitted (by default the tuned variables' input offsets;
    input terms apply to the tuned variables, output terms to the objective's model outputs), with its
    `prior.recalibrate_l2` pull towards no change, since a run has only a handful of points.
    """
    import torch

    from models.calibration import CalibratedModel, refit

    base = model.base if isinstance(model, CalibratedModel) else model
    aliases = cfg.prior_outputs
    defaults = {c.name: c.default for c in base.inputs}
    used = [e for e in evaluations if e.observed]
    x = torch.tensor(
        [[e.x.get(n, cfg.prior.constants.get(n, defaults[n])) for n in base.input_names] for e in used],
        dtype=torch.float64,
    )
    y = torch.tensor(
        [[e.channel_values[cfg.objective.pvs[a]] for a in cfg.objective.pvs] for e in used], dtype=torch.float64
    )
    outputs = [aliases[a] for a in cfg.objective.pvs]
    tuned = [v.name for v in cfg.variables if v.name in base.input_names]
    terms = cfg.prior.recalibrate_terms
    calibrated, report = refit(
        base,
        x,
        y,
        outputs,
        **{term: (tuned if term.startswith("input") else outputs) if term in terms else []
           for term in ("input_offsets", "input_scales", "output_offsets", "output_scales")},
        loss="log" if bool((y > 0).all()) else "mse",
        l2=cfg.prior.recalibrate_l2,
        steps=50,
    )
    return objective_prior(cfg, calibrated), constraint_priors(cfg, calibrated), report
