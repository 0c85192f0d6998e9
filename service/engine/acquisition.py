"""The acquisition's optimization inside bounds ∩ the max-travel box (the functions: service.engine.choices).

Optimization runs on the unit cube of the variables' bounds, where L-BFGS-B is well scaled whatever
the units. The prior is cheap and differentiable, so its own optima within the box are found first
and always start one of the acquisition's local searches: a perfect prior lands on its optimum in
one step, however small the raw-sample budget.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from botorch.acquisition import AcquisitionFunction, PosteriorMean
from botorch.models.deterministic import GenericDeterministicModel
from botorch.optim import optimize_acqf
from botorch.optim.initializers import gen_batch_initial_conditions
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from service.cancel import CancelCheck, check
from service.engine.choices import UCB, Acquisition, LogEI

__all__ = ["UCB", "Acquisition", "LogEI", "OptimizerSettings", "UnitCube", "inside", "maximize", "prior_optima"]


class OptimizerSettings(BaseModel):
    """Budgets of the acquisition and prior optimizers (what suggest() costs).

    `ftol` is L-BFGS-B's relative tolerance on the acquisition value; the default is scipy's own. The
    injector's objective has a kink (|sx - sy|) at its optimum, where line searches take about 3
    evaluations per iteration and the slowest of the batched local searches sets the time. Loosened to
    1e-6, constant-prior runs got worse: median best at step 20 171 -> 216 um, better in 10 of 40 paired
    runs, Wilcoxon p = 0.003 (python -m benchmarks.speed.tolerance). So scipy's default stays, except
    while a float32 network carries weight in the mean (`float32_prior_ftol`): the acquisition is then
    resolved only to float32's precision, and iterations below it chase rounding. There 1e-6 cut the
    evaluations per step from 219 to 131 with the shipped prior, and best-seen did not change: 60 paired
    runs, Wilcoxon p = 0.8 / 0.54 / 0.9 at steps 5 / 10 / 20 (benchmarks/results/speed/README.md).
    `maxls` caps L-BFGS-B's line searches at 8 points, not scipy's 20: on the kink they bounce, and
    with the shipped prior a step took 0.35 s instead of 0.51 (131 -> 88 evaluations) with the same
    best-seen, 80 paired runs, Wilcoxon p = 0.85 / 0.95 / 0.85 at steps 5 / 10 / 20 (python -m
    benchmarks.speed.line_search). With the constant prior the cap rarely binds: 43 -> 44 evaluations
    per step, best-seen tied in 15-19 of 20 paired runs (an ad-hoc probe).
    """

    model_config = ConfigDict(frozen=True)

    raw_samples: int = Field(128, gt=0)
    num_restarts: int = Field(4, gt=0)
    maxiter: int = Field(100, gt=0)
    maxls: int = Field(8, gt=0)  # line-search evaluations per L-BFGS-B iteration
    ftol: float = Field(2.2204460492503131e-09, gt=0)
    float32_prior_ftol: float = Field(1e-6, gt=0)
    # The prior's own optima are searched once per prior, over the whole bounds, so the search can be
    # wide: on the injector prior (9-D) 512 samples and 4 restarts found a best local minimum of
    # 145 um, 4096 and 16 one of 113 um, for 0.5 s of CPU once. The best `prior_seeds` of them,
    # projected into each step's max-travel box, start the acquisition's local searches.
    prior_raw_samples: int = Field(4096, gt=0)
    prior_restarts: int = Field(16, gt=0)
    prior_seeds: int = Field(4, gt=0)


class UnitCube:
    """The affine map between the variables' bounds and the unit cube."""

    def __init__(self, bounds: Tensor):
        self.lower, self.span = bounds[0], bounds[1] - bounds[0]

    def to_unit(self, x: Tensor) -> Tensor:
        """Physical `x` `[..., d]` mapped to the unit cube."""
        return (x - self.lower) / self.span

    def from_unit(self, u: Tensor) -> Tensor:
        """Unit-cube `u` `[..., d]` mapped to physical units."""
        return self.lower + u * self.span


class _OnUnitCube(AcquisitionFunction):
    """The acquisition on the unit cube; every evaluation first asks `cancelled` (see service.cancel)."""

    def __init__(self, acq: AcquisitionFunction, cube: UnitCube, cancelled: CancelCheck | None = None):
        super().__init__(model=acq.model)
        self.acq, self.cube, self.cancelled = acq, cube, cancelled

    def forward(self, X: Tensor) -> Tensor:
        check(self.cancelled, "optimizing the acquisition")
        return self.acq(self.cube.from_unit(X))


def prior_optima(
    maximand: Callable[[Tensor], Tensor],
    box: Tensor,
    cube: UnitCube,
    settings: OptimizerSettings,
    seed: int,
    cancelled: CancelCheck | None = None,
) -> Tensor:
    """The best `prior_seeds` local maxima of the prior's maximand within `box` (2 x d, physical),
    best first: `prior_seeds x d`."""

    def on_cube(u: Tensor) -> Tensor:
        check(cancelled, "searching the prior's optima")
        return maximand(cube.from_unit(u)).unsqueeze(-1)

    candidates, values = optimize_acqf(
        PosteriorMean(GenericDeterministicModel(on_cube, num_outputs=1)),
        bounds=cube.to_unit(box),
        q=1,
        num_restarts=settings.prior_restarts,
        raw_samples=settings.prior_raw_samples,
        options={"seed": seed, "maxiter": settings.maxiter},
        return_best_only=False,
        retry_on_optimization_warning=False,  # see maximize()
    )
    assert values is not None  # return_best_only=False: one value per restart
    best = values.argsort(descending=True)[: settings.prior_seeds]
    return inside(cube.from_unit(candidates.squeeze(-2)[best]), box)


def maximize(
    acq: AcquisitionFunction,
    box: Tensor,
    cube: UnitCube,
    seeds: Tensor,
    settings: OptimizerSettings,
    seed: int,
    cancelled: CancelCheck | None = None,
    allowed: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """The acquisition's maximizer within `box` (physical), searching from `seeds` and from the best raw samples.

    With `allowed` (physical `k x d` -> bool `k`), the best local search's end that it allows; if it
    allows none, the best of their starts that it allows (the starts are drawn where the acquisition is
    high); if none of those either, the best end regardless.
    """
    on_cube = _OnUnitCube(acq, cube, cancelled)
    unit_box = cube.to_unit(box)
    factr = settings.ftol / torch.finfo(torch.float64).eps  # scipy's unit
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
    ends, values = optimize_acqf(
        on_cube,
        bounds=unit_box,
        q=1,
        num_restarts=len(starts),
        batch_initial_conditions=starts,
        options={"maxiter": settings.maxiter, "maxls": settings.maxls, "factr": factr},
        # A line search that ends abnormally (usual on a float32 network's surface) still returns its
        # best point, and the best start wins anyway: no retry, no warning to the operator.
        retry_on_optimization_warning=False,
        return_best_only=False,
    )
    assert values is not None  # return_best_only=False: one value per start
    x = inside(cube.from_unit(ends.squeeze(-2)), box)
    best = x[values.argmax()]  # what optimize_acqf returns as its best
    if allowed is None:
        return best
    order = values.sort(descending=True, stable=True).indices  # ties: the first, as argmax
    ok = allowed(x[order])
    if ok.any():
        return x[order][ok][0]
    x0 = inside(cube.from_unit(starts.squeeze(-2)), box)
    ok = allowed(x0)
    if not ok.any():
        return best
    with torch.no_grad():
        start_values = on_cube(cube.to_unit(x0[ok]).unsqueeze(-2))
    return x0[ok][start_values.argmax()]


def inside(x: Tensor, box: Tensor) -> Tensor:
    """x clamped into box: mapping back from the unit cube may overshoot a bound by a rounding step."""
    return torch.clamp(x, box[0], box[1])
