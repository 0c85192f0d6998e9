"""What a benchmark scenario is: a simulated machine, a problem, and the priors (arms) compared on it.

A scenario is addressed by name, and a run by (scenario, arm, run index), so a Dask task carries
only strings and integers; every worker builds the scenario's world once and caches it.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from models.base import MachineModel


@dataclass(frozen=True)
class Arm:
    """One curve of a figure: a prior (or none) with a weight policy."""

    label: str
    prior: str | None = None  # name the world resolves; None: the GP's constant prior mean
    weight: Mapping[str, Any] = field(default_factory=lambda: {"kind": "fixed", "w": 1.0})
    recalibrate_every: int | None = None  # refit a CalibratedModel on the run's data every k steps
    # EngineSettings fields that differ from the engine's defaults, e.g. {"prior_optimum_starts": False}:
    # the paper's plain search, without starts from the prior's optima
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def constant(self) -> bool:
        return self.prior is None

    def prior_model(self, world: World) -> MachineModel | None:
        """The arm's prior model in `world`; None for the constant prior."""
        return None if self.prior is None else world.load_prior(self.prior)


@dataclass
class World:
    """Everything a run needs, built once per worker process."""

    problem: Any  # service.engine.Problem
    machine: MachineModel  # the ground truth the runs are measured on
    constants: dict[str, float]  # model inputs held fixed (the rest of the problem's context)
    aliases: dict[str, str]  # expression name → model output name
    expression: str
    load_prior: Callable[[str], MachineModel]
    initial_points: Callable[[int], torch.Tensor]  # run seed → [n_initial, n_variables]
    notes: dict[str, Any] = field(default_factory=dict)  # documented choices, copied into the JSON
    # online recalibration: CalibratedModel terms (``terms``) and CalibratedModel.fit keywords (``fit``)
    calibration: dict[str, dict[str, Any]] = field(default_factory=lambda: {"terms": {}, "fit": {}})

    @property
    def variable_names(self) -> list[str]:
        return [v.name for v in self.problem.variables]

    def bounds(self) -> torch.Tensor:
        return torch.tensor([[v.low for v in self.problem.variables], [v.high for v in self.problem.variables]],
                            dtype=torch.float64)

    def objective_prior(self, model: MachineModel) -> nn.Module:
        from service.engine import ObjectivePrior

        return ObjectivePrior(model, self.variable_names, self.constants, self.aliases, self.expression)


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    mirrors: str  # the seed paper's figure
    arms: tuple[Arm, ...]
    acquisition: Mapping[str, Any]
    maximize: bool
    objective_label: str
    noise: float  # relative measurement noise on the machine's outputs
    build: Callable[[], World]
    default_runs: int = 10
    default_steps: int = 20
    log_y: bool = False  # a few bad starting points would otherwise squash the curves
    # paired comparisons beyond "each arm against the constant prior": (arm, the arm it is compared with)
    comparisons: tuple[tuple[str, str], ...] = ()

    def arm(self, label: str) -> Arm:
        for a in self.arms:
            if a.label == label:
                return a
        raise KeyError(f"scenario {self.name} has no arm {label!r}; arms: {[a.label for a in self.arms]}")


def run_seed(scenario: str, run: int, base_seed: int = 0) -> int:
    """Seed of one run, the same for every arm (common random numbers), stable across processes."""
    return (zlib.crc32(scenario.encode()) + 1_000_003 * base_seed + run) % 2**31
