"""From a run config to the objects a run computes with: the prior model, the prior modules and the engine."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from service.config import RunConfig, is_model_path
from service.errors import ConfigError

log = structlog.get_logger(__name__)

if TYPE_CHECKING:  # torch and the engine: imported by the functions that use them
    from torch import nn

    from models.base import MachineModel
    from models.calibration import CalibrationReport
    from service.engine import Engine
    from service.problem import Observation
    from service.store import Evaluation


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
