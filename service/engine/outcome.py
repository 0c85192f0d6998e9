"""One measured outcome's GP, the objective's and each constraint's alike: its values, its prior mean and
weight policy, the prior's track record, its own fit and warm start.

The GP models `sign` · value, to be maximized (the objective's direction; +1 for a constraint, whose
limits BoTorch takes in the constraint's own units), its prior put through the GP's Standardize with
the outcome's weight w.
"""

from __future__ import annotations

import math

import structlog
import torch
from botorch.models import SingleTaskGP
from torch import Tensor, nn

from service.cancel import CancelCheck
from service.engine.gp import (
    FitResult,
    FitSettings,
    Hyperparameters,
    build_gp,
    fit_warm,
    weight_in_mean,
    weight_spread,
    with_hyperparameters,
)
from service.engine.policies import PriorQuality, WeightPolicy
from service.engine.prior import PriorFunction
from service.engine.state import ConstraintState
from service.problem import Constraint, Problem

_log = structlog.get_logger(__name__)


class OutcomeModel:
    """One outcome's GP: its values as measured, its prior's predictions at them, and the hyperparameters
    adopted from its last fit (`fit`, then `adopt`)."""

    def __init__(self, name: str, problem: Problem, weight: WeightPolicy, sign: float = 1.0):
        self.name, self.problem, self.weight, self.sign = name, problem, weight, sign
        self.values: list[float] = []
        self.predictions: list[float] = []  # the prior's prediction at each observation (NaN without one)
        self.prior: PriorFunction | None = None
        self.fit_result = FitResult(True, "not fitted yet", 0.0)
        self._model: SingleTaskGP | None = None
        self._hyper: Hyperparameters | None = None
        self._quality: dict[int, PriorQuality] = {}  # of the first k values: computed once per k and prior

    def set_prior(self, module: nn.Module | None, x: list[Tensor]) -> None:
        """Use `module` as the prior (None: constant prior), its predictions redone at `x`, the points
        observed so far (every variable, physical units)."""
        self.prior = PriorFunction(module, self.problem, sign=self.sign) if module is not None else None
        self.predictions = self.predict_prior(torch.stack(x)).tolist() if x and self.prior else [math.nan] * len(x)
        self._quality.clear()
        self.invalidate()

    def add(self, point: Tensor, value: float) -> None:
        """Record `value` at `point` (every variable, physical units) and the prior's prediction there."""
        self.values.append(value)
        self.predictions.append(float(self.predict_prior(point.unsqueeze(0))[0]) if self.prior else math.nan)
        self.invalidate()

    @property
    def built(self) -> bool:
        """Whether the GP on every value is at hand (else `fitted` builds it)."""
        return self._model is not None

    def invalidate(self) -> None:
        """Drop the GP: the next `fitted` builds a new one with the adopted hyperparameters."""
        self._model = None

    def predict_prior(self, x: Tensor) -> Tensor:
        """The prior's values at `x` `[..., n_variables]` (physical units), without gradient."""
        assert self.prior is not None
        with torch.no_grad():
            return self.prior(x)

    def signed(self) -> list[float]:
        """Every value as the GP models it, to be maximized: `sign` · value."""
        return [self.sign * v for v in self.values]

    def targets(self, k: int) -> Tensor:
        """The first `k` signed values, the GP's training targets."""
        return torch.tensor(self.signed()[:k], dtype=torch.float64)

    @property
    def quality(self) -> PriorQuality:
        """The prior's track record on every value so far."""
        return self.quality_of_first(len(self.values))

    def quality_of_first(self, k: int) -> PriorQuality:
        """The prior's track record on the first `k` values (no r or MAE without a prior)."""
        if self.prior is None:
            return PriorQuality(step=k, r=None, mae=None)
        if k not in self._quality:
            self._quality[k] = PriorQuality.of(self.predictions[:k], self.values[:k])
        return self._quality[k]

    @property
    def prior_weight(self) -> float:
        """w in the mean of the GP on every value so far; 0 without a prior."""
        return self.weight_of_first(len(self.values))

    def weight_of_first(self, k: int) -> float:
        """w in the mean of a GP on the first `k` values: a learned weight's last fit, else the policy's
        from the prior's track record; 0 without a prior."""
        return weight_in_mean(self.weight, self.quality_of_first(k), self._hyper) if self.prior is not None else 0.0

    def fit(
        self, x_free: Tensor, bounds: Tensor, settings: FitSettings, cancelled: CancelCheck | None = None
    ) -> tuple[FitResult, Hyperparameters | None, SingleTaskGP]:
        """Hyperparameters fitted on the first `len(x_free)` values, warm-started from the last good
        ones, and the GP that holds them; what to `adopt` (nothing changes here)."""
        model = self._build(x_free, bounds, len(x_free))
        return (*fit_warm(model, settings, self._hyper, cancelled), model)

    def adopt(self, fit: FitResult, hyperparameters: Hyperparameters | None, model: SingleTaskGP | None) -> None:
        """Take a fit's result; `model`: its GP if it was on every value (else the next `fitted` builds one)."""
        if not fit.ok:
            _log.warning("fit failed", outcome=self.name, message=fit.message)
        self.fit_result, self._hyper, self._model = fit, hyperparameters, model

    def fitted(self, x_free: Tensor, bounds: Tensor) -> SingleTaskGP:
        """The GP on every value, with the adopted hyperparameters (the initial ones if none were)."""
        if self._model is None:
            self._model = with_hyperparameters(self._build(x_free, bounds, len(self.values)), self._hyper)
        return self._model

    def _build(self, x_free: Tensor, bounds: Tensor, k: int) -> SingleTaskGP:
        prior = self.prior.maximand if self.prior else None
        spread = weight_spread(self.weight, self.quality_of_first(k))  # build_gp ignores it without a prior
        return build_gp(x_free, self.targets(k), bounds, prior, self.weight_of_first(k), spread)

    @property
    def hyperparameters(self) -> Hyperparameters | None:
        """A copy of the adopted hyperparameters; None until a fit succeeds or `load` gives some."""
        return {k: v.clone() for k, v in self._hyper.items()} if self._hyper is not None else None

    def load(self, values: Hyperparameters) -> None:
        """Adopt `values` (e.g. another engine's `hyperparameters`) without fitting."""
        self._hyper = {k: v.detach().clone() for k, v in values.items()}
        self.invalidate()


class ConstraintModel(OutcomeModel):
    """A constraint's outcome model: its values in their own units (not sign-flipped) and its limit."""

    def __init__(self, constraint: Constraint, problem: Problem, weight: WeightPolicy):
        super().__init__(constraint.name, problem, weight)
        self.constraint = constraint

    def bound(self) -> tuple[float | None, float | None]:
        """(lower, upper) in BoTorch's form."""
        return (self.constraint.above, None) if self.constraint.above is not None else (None, self.constraint.below)

    def state(self) -> ConstraintState:
        """The model's state on every value so far, for EngineState."""
        q = self.quality
        return ConstraintState(
            name=self.name, below=self.constraint.below, above=self.constraint.above,
            n_violations=sum(not self.constraint.held(v) for v in self.values),
            last=self.values[-1] if self.values else None, prior_r=q.r, prior_mae=q.mae, prior_w=self.prior_weight,
            fit_ok=self.fit_result.ok, fit_message=self.fit_result.message,
        )
