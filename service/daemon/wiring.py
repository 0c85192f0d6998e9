"""From a run config to the objects of a run: the config file itself, the prior model, the engine."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.config import ConfigError, RunConfig

if TYPE_CHECKING:  # torch and the engine: imported by the functions that use them
    from torch import nn

    from models.base import MachineModel
    from models.calibration import CalibrationReport
    from service.engine import Engine
    from service.store import Evaluation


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


def load_prior_model(cfg: RunConfig) -> MachineModel | None:
    """The machine model named by prior.model (and its calibration), or None for a constant prior.

    prior.model is a shipped model's name, a model YAML path (relative paths from the config's
    folder), or `sim:NAME[:SPECIES]` for a machine's own simulator (see models.registry).
    """
    name = cfg.prior.model
    if name is None:
        return None
    if name.startswith("sim:"):
        from models.registry import simulator_of

        try:
            return simulator_of(name)
        except (KeyError, ValueError) as err:
            raise ConfigError(f"prior.model: {err.args[0]}") from None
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


def objective_prior(cfg: RunConfig, model: MachineModel) -> nn.Module:
    """The prior mean of the run's objective: the model's outputs through the objective's expression."""
    from service.engine import ObjectivePrior

    assert cfg.objective.expression is not None  # RunConfig requires it
    return ObjectivePrior(
        model,
        variable_names=[v.name for v in cfg.variables],
        constants=cfg.prior.constants,
        aliases=cfg.prior.outputs or cfg.objective.pvs,
        expression=cfg.objective.expression,
    )


def engine_of(
    cfg: RunConfig, prior_model: MachineModel | None, evaluations: Sequence[tuple[Mapping[str, float], float]] = ()
) -> Engine:
    """A fresh engine, or one rebuilt from stored (x, y) pairs (resume)."""
    from service.engine import Engine

    prior = None if prior_model is None else objective_prior(cfg, prior_model)
    kwargs: dict[str, Any] = dict(prior=prior, weight=cfg.prior.weight, acquisition=cfg.acquisition, seed=cfg.seed)
    if evaluations:
        return Engine.from_evaluations(cfg.problem, evaluations, **kwargs)
    return Engine(cfg.problem, **kwargs)


def recalibrate(
    cfg: RunConfig, model: MachineModel, evaluations: Sequence[Evaluation]
) -> tuple[nn.Module, CalibrationReport]:
    """Refit the prior's calibration from this run's evaluations; return (new objective prior, report).

    Input offsets of the tuned variables are fitted (scales and outputs stay), with an l2 pull towards
    no change, since a run has only a handful of points.
    """
    import torch

    from models.calibration import CalibratedModel, refit

    base = model.base if isinstance(model, CalibratedModel) else model
    aliases = cfg.prior.outputs or cfg.objective.pvs
    defaults = {c.name: c.default for c in base.inputs}
    used = [e for e in evaluations if e.observed]
    x = torch.tensor(
        [[e.x.get(n, cfg.prior.constants.get(n, defaults[n])) for n in base.input_names] for e in used],
        dtype=torch.float64,
    )
    y = torch.tensor(
        [[e.channel_values[cfg.objective.pvs[a]] for a in cfg.objective.pvs] for e in used], dtype=torch.float64
    )
    calibrated, report = refit(
        base,
        x,
        y,
        [aliases[a] for a in cfg.objective.pvs],
        input_offsets=[v.name for v in cfg.variables if v.name in base.input_names],
        input_scales=[],
        loss="log" if bool((y > 0).all()) else "mse",
        l2=10.0,
        steps=50,
    )
    return objective_prior(cfg, calibrated), report
