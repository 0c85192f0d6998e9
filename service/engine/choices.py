"""What a run config chooses for the engine's acquisition function: pydantic specs without torch, so that
configs load (and the daemon serves its PVs) before BoTorch is imported; `build` imports it."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:
    from botorch.acquisition import AcquisitionFunction
    from botorch.models.model import Model


Bounds = dict[int, tuple[float | None, float | None]]  # output index → (lower, upper) of a constraint


class LogEI(BaseModel):
    """Analytic log expected improvement (q = 1) over the best observation."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ei"] = "ei"

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        """Log EI over `best_f` (the best observation, sign applied), with the closed-form gradient
        (service.engine.log_ei)."""
        from service.engine.log_ei import AnalyticLogEI

        return AnalyticLogEI(model, best_f=best_f)

    def build_constrained(
        self, model: Model, best_feasible: float | None, y: list[float], bounds: Bounds
    ) -> AcquisitionFunction:
        """Constrained log EI over the best feasible observation (see service.engine.constrained)."""
        from service.engine.constrained import log_cei

        return log_cei(model, best_feasible, bounds)


class UCB(BaseModel):
    """Upper confidence bound μ + sqrt(beta)·σ (BoTorch's convention for beta)."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ucb"] = "ucb"
    beta: float = Field(2.0, ge=0.0, description="exploration weight: μ + sqrt(beta)·σ")

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        """BoTorch's analytic UpperConfidenceBound; `best_f` is not used."""
        from botorch.acquisition import analytic

        return analytic.UpperConfidenceBound(model, beta=self.beta)

    def build_constrained(
        self, model: Model, best_feasible: float | None, y: list[float], bounds: Bounds
    ) -> AcquisitionFunction:
        """UCB weighted by the probability of feasibility (see service.engine.constrained)."""
        import statistics

        from service.engine.constrained import LogFeasibleUCB

        spread = statistics.pstdev(y) if len(y) > 1 else 1.0
        return LogFeasibleUCB(model, self.beta, min(y), spread, bounds)


Acquisition = Annotated[LogEI | UCB, Field(discriminator="kind")]
