"""Log expected improvement whose gradient is one autograd node.

BoTorch's LogExpectedImprovement computes log EI = log σ + log h(u), h(u) = φ(u) + u Φ(u),
u = (μ − f*) / σ, through two numerically careful branches that autograd differentiates op by op: 6-12 %
of an acquisition evaluation's time with the NN prior. Its derivatives have a closed form,
h′(u) = Φ(u), so

    ∂ log EI / ∂μ = Φ(u) / (σ h(u)),   ∂ log EI / ∂σ = φ(u) / (σ h(u)),

computed as exp(log Φ(u) − log h(u)) and exp(log φ(u) − log h(u)): stable wherever BoTorch's value is.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from botorch.acquisition.analytic import LogExpectedImprovement, _log_ei_helper
from botorch.utils.transforms import t_batch_mode_transform
from torch import Tensor

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class AnalyticLogEI(LogExpectedImprovement):
    """BoTorch's LogExpectedImprovement (maximization, q = 1) with the closed-form gradient: the same
    values, the same gradients to rounding (tests/service/engine/test_log_ei.py)."""

    def __init__(self, model: Any, best_f: float | Tensor):
        super().__init__(model, best_f=best_f, maximize=True)

    @t_batch_mode_transform(expected_q=1)  # type: ignore[arg-type]
    def forward(self, X: Tensor) -> Tensor:
        """log EI at each point of `X` `[b, 1, d]`: `[b]`, its gradient from `_LogEI`'s closed form."""
        mean, sigma = self._mean_and_sigma(X)
        return _LogEI.apply(mean, sigma, self.best_f).squeeze(-1)


class _LogEI(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, mean: Tensor, sigma: Tensor, best_f: Tensor) -> Tensor:
        u = (mean - best_f) / sigma
        log_h = _log_ei_helper(u)
        ctx.save_for_backward(u, sigma, log_h)
        return log_h + sigma.log()

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, Tensor, None]:
        u, sigma, log_h = ctx.saved_tensors
        d_mean = torch.exp(torch.special.log_ndtr(u) - log_h) / sigma
        d_sigma = torch.exp(-0.5 * u.square() - _LOG_SQRT_2PI - log_h) / sigma
        return grad * d_mean, grad * d_sigma, None
