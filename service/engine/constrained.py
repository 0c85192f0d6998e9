"""Acquisitions with constraint models: the objective's GP and one GP per constraint, stacked into one
multi-output model (`closed_form.Stacked`, output 0 the objective, output i the i-th constraint).

- EI: BoTorch's LogConstrainedExpectedImprovement, log EI over the best *feasible* observation plus
  the log probability of feasibility; while no observation is feasible, the log probability of
  feasibility alone (find the feasible region first).
- UCB: log of a positive UCB gain plus the log probability of feasibility, i.e. UCB weighted by the
  probability of feasibility. UCB itself may be negative, so the gain is softplus((UCB − y_min) / s),
  y_min the lowest observation and s their spread: a monotone, positive version of UCB.

Constraint bounds are in the constraint's own units (the models' posteriors are untransformed).
"""

from __future__ import annotations

import math

import torch
from botorch.acquisition.analytic import (
    AnalyticAcquisitionFunction,
    ConstrainedAnalyticAcquisitionFunctionMixin,
    LogConstrainedExpectedImprovement,
    LogProbabilityOfFeasibility,
)
from botorch.models.model import Model
from botorch.utils.transforms import t_batch_mode_transform
from torch import Tensor

Bounds = dict[int, tuple[float | None, float | None]]  # output index → (lower, upper), BoTorch's form


def log_cei(model: Model, best_feasible: float | None, bounds: Bounds) -> AnalyticAcquisitionFunction:
    """Constrained log EI on `model` (output 0 the objective, to be maximized)."""
    if best_feasible is None:
        return LogProbabilityOfFeasibility(model, bounds)
    return LogConstrainedExpectedImprovement(model, best_f=best_feasible, objective_index=0, constraints=bounds)


class LogFeasibleUCB(AnalyticAcquisitionFunction, ConstrainedAnalyticAcquisitionFunctionMixin):
    """log softplus((μ + √β σ − y_min) / s) + log P(feasible), output 0 the objective (maximized)."""

    _log: bool = True

    def __init__(self, model: Model, beta: float, y_min: float, y_scale: float, bounds: Bounds):
        super().__init__(model=model, allow_multi_output=True)
        self.posterior_transform = None
        self.objective_index = 0
        self.root_beta, self.y_min = math.sqrt(beta), y_min
        self.y_scale = y_scale if y_scale > 0 and math.isfinite(y_scale) else 1.0
        ConstrainedAnalyticAcquisitionFunctionMixin.__init__(self, bounds)

    @t_batch_mode_transform(expected_q=1)  # type: ignore[arg-type]
    def forward(self, X: Tensor) -> Tensor:
        """The acquisition at each point of `X` `[b, 1, d]` (physical units): `[b]`."""
        means, sigmas = self._mean_and_sigma(X)
        assert sigmas is not None
        z = (means[..., 0] + self.root_beta * sigmas[..., 0] - self.y_min) / self.y_scale
        # log softplus(z) → z far below 0, where softplus underflows
        log_gain = torch.where(z < -30, z, torch.nn.functional.softplus(z.clamp_min(-30)).log())
        return log_gain + self._compute_log_prob_feas(means=means, sigmas=sigmas)
