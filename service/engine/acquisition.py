"""Acquisition functions, and their optimization inside bounds ∩ the max-travel box.

Optimization runs on the unit cube of the variables' bounds, where L-BFGS-B is well scaled whatever
the units. The prior is cheap and differentiable, so its own optima within the box are found first
and always start one of the acquisition's local searches: a perfect prior lands on its optimum in
one step, however small the raw-sample budget.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Literal

import torch
from botorch.acquisition import AcquisitionFunction, PosteriorMean, analytic
from botorch.models.deterministic import GenericDeterministicModel
from botorch.models.model import Model
from botorch.optim import optimize_acqf
from botorch.optim.initializers import gen_batch_initial_conditions
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor


class LogEI(BaseModel):
    """Analytic log expected improvement (q = 1) over the best observation."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ei"] = "ei"

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        return analytic.LogExpectedImprovement(model, best_f=best_f)


class UCB(BaseModel):
    """Upper confidence bound μ + sqrt(beta)·σ (BoTorch's convention for beta)."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ucb"] = "ucb"
    beta: float = Field(2.0, ge=0.0)

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        return analytic.UpperConfidenceBound(model, beta=self.beta)


Acquisition = Annotated[LogEI | UCB, Field(discriminator="kind")]


class OptimizerSettings(BaseModel):
    """Budgets of the acquisition and prior optimizers (what suggest() costs)."""

    model_config = ConfigDict(frozen=True)

    raw_samples: int = Field(128, gt=0)
    num_restarts: int = Field(4, gt=0)
    # The prior is cheap: search it widely, so that its global optimum is among the seeds (with 256
    # samples and 2 restarts a perfect Hartmann-6 prior led to its second-best minimum in 1 of 6 runs).
    prior_raw_samples: int = Field(512, gt=0)
    prior_restarts: int = Field(4, gt=0)
    maxiter: int = Field(100, gt=0)


class UnitCube:
    """The affine map between the variables' bounds and the unit cube."""

    def __init__(self, bounds: Tensor):
        self.lower, self.span = bounds[0], bounds[1] - bounds[0]

    def to_unit(self, x: Tensor) -> Tensor:
        return (x - self.lower) / self.span

    def from_unit(self, u: Tensor) -> Tensor:
        return self.lower + u * self.span


class _OnUnitCube(AcquisitionFunction):
    def __init__(self, acq: AcquisitionFunction, cube: UnitCube):
        super().__init__(model=acq.model)
        self.acq, self.cube = acq, cube

    def forward(self, X: Tensor) -> Tensor:
        return self.acq(self.cube.from_unit(X))


def prior_optima(
    maximand: Callable[[Tensor], Tensor], box: Tensor, cube: UnitCube, settings: OptimizerSettings, seed: int
) -> Tensor:
    """Local maxima of the prior's maximand within `box` (2 x d, physical): `prior_restarts x d`."""
    model = GenericDeterministicModel(lambda u: maximand(cube.from_unit(u)).unsqueeze(-1), num_outputs=1)
    candidates, _ = optimize_acqf(
        PosteriorMean(model),
        bounds=cube.to_unit(box),
        q=1,
        num_restarts=settings.prior_restarts,
        raw_samples=settings.prior_raw_samples,
        options={"seed": seed, "maxiter": settings.maxiter},
        return_best_only=False,
        retry_on_optimization_warning=False,  # see maximize()
    )
    return inside(cube.from_unit(candidates.squeeze(-2)), box)


def maximize(
    acq: AcquisitionFunction, box: Tensor, cube: UnitCube, seeds: Tensor, settings: OptimizerSettings, seed: int
) -> Tensor:
    """The acquisition's maximizer within `box` (physical), searching from `seeds` and from the best raw samples."""
    on_cube = _OnUnitCube(acq, cube)
    unit_box = cube.to_unit(box)
    starts = gen_batch_initial_conditions(
        on_cube,
        bounds=unit_box,
        q=1,
        num_restarts=settings.num_restarts,
        raw_samples=settings.raw_samples,
        options={"seed": seed},
    )
    if len(seeds):
        starts = torch.cat([starts, cube.to_unit(seeds).unsqueeze(-2)])
    candidate, _ = optimize_acqf(
        on_cube,
        bounds=unit_box,
        q=1,
        num_restarts=len(starts),
        batch_initial_conditions=starts,
        options={"maxiter": settings.maxiter},
        # A line search that ends abnormally (usual on a float32 network's surface) still returns its
        # best point, and the best start wins anyway: no retry, no warning to the operator.
        retry_on_optimization_warning=False,
    )
    return inside(cube.from_unit(candidate.squeeze(-2)), box)


def inside(x: Tensor, box: Tensor) -> Tensor:
    """x clamped into box: mapping back from the unit cube may overshoot a bound by a rounding step."""
    return torch.clamp(x, box[0], box[1])
