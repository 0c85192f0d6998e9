"""A run's data from before its first write: an earlier run's or a file's evaluations (SEED_RUN,
`initial: from_run | from_file`), and the envelope a resumed run obeys."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from service.config import RunConfig
from service.daemon.configs import config_path
from service.errors import ConfigError

if TYPE_CHECKING:
    from service.problem import Observation
    from service.store import RunStore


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
