"""What a run config chooses for the engine's acquisition function: pydantic specs without torch, so that
configs load (and the daemon serves its PVs) before BoTorch is imported; `build` imports it."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:
    from botorch.acquisition import AcquisitionFunction
    from botorch.models.model import Model


class LogEI(BaseModel):
    """Analytic log expected improvement (q = 1) over the best observation."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ei"] = "ei"

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        from botorch.acquisition import analytic

        return analytic.LogExpectedImprovement(model, best_f=best_f)


class UCB(BaseModel):
    """Upper confidence bound μ + sqrt(beta)·σ (BoTorch's convention for beta)."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["ucb"] = "ucb"
    beta: float = Field(2.0, ge=0.0)

    def build(self, model: Model, best_f: float) -> AcquisitionFunction:
        from botorch.acquisition import analytic

        return analytic.UpperConfidenceBound(model, beta=self.beta)


Acquisition = Annotated[LogEI | UCB, Field(discriminator="kind")]
