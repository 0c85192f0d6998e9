"""From a RunConfig to the objects of a run: the engine's problem and prior, the guard's limits."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from torch import nn

from service.config import ConfigError, RunConfig
from service.machine import Actuator, Limit


def problem_of(cfg: RunConfig):
    from service.engine import Objective, Problem, Variable

    return Problem(
        variables=[
            Variable(name=v.name, unit=v.unit, low=v.low, high=v.high, max_step=v.max_travel,
                     fixed=v.low if v.low == v.high else None)
            for v in cfg.variables
        ],
        objective=Objective(name=cfg.objective.name, direction=cfg.objective.direction),
    )


def load_prior_model(cfg: RunConfig) -> nn.Module | None:
    """The machine model named by prior.model (and its calibration), or None for a constant prior.

    prior.model is a shipped model's name, a model YAML path (relative paths from the configs
    folder), or `sim:injector` / `sim:amis[:SPECIES]` for the project's own simulators.
    """
    name = cfg.prior.model
    if name is None:
        return None
    if name.startswith("sim:"):
        kind, _, species = name[4:].partition(":")
        if kind == "injector":
            from models.injector import InjectorSimulator

            return InjectorSimulator()
        if kind == "amis":
            from models.amis import AmisSimulator

            return AmisSimulator(species=species or "14N")
        raise ConfigError(f"prior.model: unknown simulator {name!r}; use sim:injector or sim:amis[:SPECIES]")
    from models.io import load_model, load_shipped, shipped_path

    if shipped_path(name).exists():
        model = load_shipped(name)
    elif Path(name).suffix in (".yaml", ".yml"):
        path = _beside_config(cfg, name)
        if not path.exists():
            raise ConfigError(f"prior.model: no model file {path}")
        model = load_model(path, trust=cfg.prior.trust)
    else:
        raise ConfigError(f"prior.model: {name!r} is neither a shipped model nor a model YAML path")
    if cfg.prior.calibration:
        from models.calibration import CalibratedModel

        model = CalibratedModel.load(_beside_config(cfg, cfg.prior.calibration), model)
    return model


def _beside_config(cfg: RunConfig, name: str) -> Path:
    """A relative path is relative to the config file's folder (else to the working directory)."""
    path = Path(name)
    return path if path.is_absolute() or cfg.source is None else cfg.source.parent / path


def objective_prior(cfg: RunConfig, model: nn.Module) -> nn.Module:
    from service.engine import ObjectivePrior

    return ObjectivePrior(
        model,
        variable_names=[v.name for v in cfg.variables],
        constants=cfg.prior.constants,
        aliases=cfg.prior.outputs or cfg.objective.pvs,
        expression=cfg.objective.expression,
    )


def engine_of(cfg: RunConfig, prior_model: nn.Module | None, evaluations: Sequence[tuple[Mapping[str, float], float]] = ()):
    """A fresh engine, or one rebuilt from stored (x, y) pairs (resume)."""
    from service.engine import Engine

    kwargs = dict(
        prior=None if prior_model is None else objective_prior(cfg, prior_model),
        weight=cfg.prior.weight,
        acquisition=cfg.acquisition,
        seed=cfg.seed,
    )
    problem = problem_of(cfg)
    if evaluations:
        return Engine.from_evaluations(problem, evaluations, **kwargs)
    return Engine(problem, **kwargs)


def limits_of(cfg: RunConfig) -> dict[str, Limit]:
    return {v.setpoint_pv: Limit(v.low, v.high, v.max_travel) for v in cfg.variables}


def actuators_of(cfg: RunConfig) -> list[Actuator]:
    return [Actuator(v.setpoint_pv, v.readback_pv, v.atol, v.rtol) for v in cfg.variables]


def load_config(configs: Path, name: str) -> RunConfig:
    """`name` or `name.yaml` inside the configs folder, nowhere else."""
    name = name.strip()
    if not name:
        raise ConfigError("CONFIG is empty: write the name of a run config first")
    if "/" in name or "\\" in name or name.startswith("."):
        raise ConfigError(f"CONFIG {name!r}: give a config name from the configs folder, not a path")
    path = configs / name
    if path.suffix not in (".yaml", ".yml"):
        path = path.with_name(path.name + ".yaml")
    if not path.exists():
        known = sorted(p.stem for p in configs.glob("*.yaml"))
        raise ConfigError(f"no run config {name!r} in the configs folder; known: {', '.join(known) or 'none'}")
    return RunConfig.from_yaml(path)


def recalibrate(cfg: RunConfig, model: nn.Module, evaluations: Sequence) -> tuple[nn.Module, object]:
    """Refit the prior's calibration from this run's evaluations; return (new objective prior, report).

    Input offsets of the tuned variables are fitted (scales and outputs stay), with an l2 pull towards
    no change, since a run has only a handful of points.
    """
    import torch

    from models.calibration import CalibratedModel

    base = model.base if isinstance(model, CalibratedModel) else model
    variables = [v.name for v in cfg.variables if v.name in base.input_names]
    calibrated = CalibratedModel(base, input_offsets=variables, input_scales=[])
    aliases = cfg.prior.outputs or cfg.objective.pvs
    outputs = [aliases[a] for a in cfg.objective.pvs]
    defaults = {c.name: c.default for c in base.inputs}
    used = [e for e in evaluations if e.observed]
    x = torch.tensor(
        [[e.x.get(n, cfg.prior.constants.get(n, defaults[n])) for n in base.input_names] for e in used], dtype=torch.float64
    )
    y = torch.tensor([[e.channel_values[cfg.objective.pvs[a]] for a in cfg.objective.pvs] for e in used], dtype=torch.float64)
    loss = "log" if bool((y > 0).all()) else "mse"
    report = calibrated.fit(x, y, output_names=outputs, loss=loss, l2=10.0, steps=50)
    return objective_prior(cfg, calibrated), report
