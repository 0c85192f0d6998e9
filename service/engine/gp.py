"""Building and fitting the GP: SingleTaskGP in float64, Normalize on the bounds, Standardize outcomes."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from botorch.exceptions.warnings import OptimizationWarning
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.optim.core import OptimizationStatus
from botorch.optim.fit import fit_gpytorch_mll_scipy
from botorch.optim.utils import get_parameters_and_bounds
from gpytorch.mlls import ExactMarginalLogLikelihood
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from service.cancel import CancelCheck, Cancelled, check
from service.engine import likelihood
from service.engine.policies import LearnedWeight, PriorQuality, WeightPolicy
from service.engine.prior import LEARNED_WEIGHT, PriorMean

Hyperparameters = dict[str, Tensor]


class FitSettings(BaseModel):
    """L-BFGS-B budget of a hyperparameter fit. Warm starts converge in few iterations; the loose
    ftol changes the MLL in its 4th digit and the fit time by 3-10x (measured at d = 13)."""

    model_config = ConfigDict(frozen=True)

    maxiter: int = Field(100, gt=0)
    ftol: float = Field(1e-6, gt=0)


@dataclass(frozen=True)
class FitResult:
    """A hyperparameter fit's outcome: whether it succeeded, what happened (or what was kept), its wall time in s."""

    ok: bool
    message: str
    seconds: float


def build_gp(
    train_x: Tensor,
    train_y: Tensor,
    bounds: Tensor,
    prior: Callable[[Tensor], Tensor] | None = None,
    weight: float = 0.0,
    weight_spread: float | None = None,
) -> SingleTaskGP:
    """A GP on `train_x` `[*batch, n, d]` (physical) and `train_y` `[*batch, n]` (to be maximized),
    inputs normalized on `bounds` `[2, d]` (low; high), outcomes standardized; not yet fitted.

    `prior` maps physical `[..., d]` to `[...]` in the units of `train_y`. Without it, or at a fixed
    weight of 0, the mean is BoTorch's plain ConstantMean: the constant-prior baseline. Both name the
    constant `mean_module.raw_constant`, so hyperparameters carry over when w reaches 0. With
    `weight_spread`, w is learned (PriorMean), starting from `weight`, and the prior stays in the mean
    at any w, so that the fit may raise it again.
    """
    batch_shape = train_x.shape[:-2]
    normalize = Normalize(train_x.shape[-1], bounds=bounds)
    standardize = Standardize(m=1, batch_shape=batch_shape)
    mean = None
    if prior is not None and (weight > 0 or weight_spread is not None):
        mean = PriorMean(prior, normalize, standardize, weight, batch_shape=batch_shape, weight_spread=weight_spread)
    model = SingleTaskGP(
        train_x, train_y.unsqueeze(-1), mean_module=mean, input_transform=normalize, outcome_transform=standardize
    )
    if mean is not None:
        mean.remember(normalize.transform(train_x))
    return model


def weight_spread(policy: WeightPolicy, quality: PriorQuality) -> float | None:
    """The hyperprior spread of a learned weight not dropped (`build_gp`'s `weight_spread`); None otherwise."""
    return policy.spread if isinstance(policy, LearnedWeight) and not policy.dropped(quality) else None


def weight_in_mean(policy: WeightPolicy, quality: PriorQuality, fitted: Hyperparameters | None) -> float:
    """w as the GP's mean uses it: a learned weight's last fit (its initial value before one, 0 while
    dropped), else the policy's from the prior's track record."""
    if weight_spread(policy, quality) is not None and fitted is not None and LEARNED_WEIGHT in fitted:
        return float(fitted[LEARNED_WEIGHT].reshape(-1)[0])
    return policy.weight(quality)


def hyperparameters(model: SingleTaskGP) -> Hyperparameters:
    """Detached copies of `model`'s parameters, by name."""
    return {name: p.detach().clone() for name, p in model.named_parameters()}


def load_hyperparameters(model: SingleTaskGP, values: Mapping[str, Tensor]) -> None:
    """Copy `values` into `model`'s parameters of the same name and shape; the others keep theirs."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name in values and values[name].shape == p.shape:
                p.copy_(values[name])


def fit_gp(
    model: SingleTaskGP,
    settings: FitSettings,
    start: Mapping[str, Tensor] | None = None,
    cancelled: CancelCheck | None = None,
) -> FitResult:
    """Maximize the marginal likelihood from `start` (warm start) or the model's initial values.

    The objective is service.engine.likelihood's closed form where it covers the model, else
    GPyTorch's. One L-BFGS-B run, no random restarts: from a warm start they cost time and rarely help. If the fit
    fails, the model keeps the hyperparameters it started from and the result says so. `cancelled` is
    asked after every iteration: Cancelled is raised, the model's hyperparameters put back as they were.
    """
    t0 = time.perf_counter()
    if start is not None:
        load_hyperparameters(model, start)
    before = hyperparameters(model)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.train()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", OptimizationWarning)
            parameters, _ = get_parameters_and_bounds(mll, requires_grad=True)
            result = fit_gpytorch_mll_scipy(
                mll,
                parameters=parameters,
                closure=likelihood.MarginalLikelihood(mll, parameters) if likelihood.supports(mll) else None,
                options={"maxiter": settings.maxiter, "ftol": settings.ftol},
                callback=lambda parameters, result: check(cancelled, "fitting the GP"),
            )
        problem = _problem(result.status, result.fval, model, caught)
    except Cancelled:
        load_hyperparameters(model, before)
        mll.eval()
        raise
    except Exception as err:  # noqa: BLE001 - a failed fit must never leave a half-fitted model behind
        problem = f"{type(err).__name__}: {err}"
    if problem is not None:
        load_hyperparameters(model, before)
    mll.eval()
    if problem is not None:
        kept = "the previous step's hyperparameters" if start is not None else "the initial hyperparameters"
        return FitResult(False, f"fit failed ({problem}); kept {kept}", time.perf_counter() - t0)
    return FitResult(True, f"{result.status.name.lower()} after {result.step} iterations", time.perf_counter() - t0)


def fit_warm(
    model: SingleTaskGP,
    settings: FitSettings,
    last_good: Hyperparameters | None,
    cancelled: CancelCheck | None = None,
) -> tuple[FitResult, Hyperparameters | None]:
    """Fit `model` warm-started from `last_good`; returns the fit's result and the hyperparameters to
    keep: the new ones if the fit succeeded, else `last_good`."""
    result = fit_gp(model, settings, start=last_good, cancelled=cancelled)
    return result, hyperparameters(model) if result.ok else last_good


def with_hyperparameters(model: SingleTaskGP, values: Hyperparameters | None) -> SingleTaskGP:
    """`model` holding `values` (its initial hyperparameters if None), in eval mode."""
    if values is not None:
        load_hyperparameters(model, values)
    model.eval()
    return model


def _problem(status: OptimizationStatus, fval: float, model: SingleTaskGP, caught: list) -> str | None:
    if status not in (OptimizationStatus.SUCCESS, OptimizationStatus.STOPPED):
        return f"optimizer status {status.name}: " + "; ".join(str(w.message) for w in caught)
    if not torch.isfinite(torch.as_tensor(fval)) or not all(p.isfinite().all() for p in model.parameters()):
        return "non-finite marginal likelihood or hyperparameters"
    return None
