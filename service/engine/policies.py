"""How much of the NN prior the GP uses: m'(x) = w·m(x) + (1 − w)·c, with c the GP's trainable constant.

The policies are the seed paper's recovery methods. Each maps the prior's track record so far
(`PriorQuality`) to w in [0, 1].

"Step" is the number of observations the engine holds, initial points included: the suggestion
made after n observations is step n. So LinearFlattening(n_steps=10) uses the full prior for the
first suggestion from no data and a flat prior from the 10th observation on. Counting observations,
not calls, makes w a function of the data alone, so an engine rebuilt from stored evaluations has
the same w.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from models.metrics import mae, pearson


@dataclass(frozen=True)
class PriorQuality:
    """The prior's accuracy on the evaluations so far (the paper's Pearson r and MAE)."""

    step: int
    r: float | None  # None while undefined: fewer than 3 distinct predictions, or constant measurements
    mae: float | None  # None without data

    @classmethod
    def of(cls, predictions: Sequence[float], observations: Sequence[float]) -> PriorQuality:
        """The quality of `predictions` against `observations` (equally long); the step is their number."""
        return cls(step=len(observations), r=pearson(predictions, observations), mae=mae(predictions, observations))


class FixedWeight(BaseModel):
    """w fixed for the whole run (the paper's plain NN prior is w = 1)."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["fixed"] = "fixed"
    w: float = Field(1.0, ge=0.0, le=1.0, description="the weight, at every step (1: the prior as it is)")

    def weight(self, quality: PriorQuality) -> float:
        """`w`, whatever the track record."""
        return self.w


class LinearFlattening(BaseModel):
    """w = max(0, 1 − step / n_steps): the prior fades out linearly and is flat from step n_steps on."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["linear"] = "linear"
    n_steps: int = Field(10, gt=0, le=10_000, description="the step from which the prior is flat (w = 0)")

    def weight(self, quality: PriorQuality) -> float:
        """1 − step / n_steps, floored at 0."""
        return max(0.0, 1.0 - quality.step / self.n_steps)


class CorrelationAdaptive(BaseModel):
    """w = clip(r − w0, 0, 1); `initial` until r is defined."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["correlation"] = "correlation"
    w0: float = Field(0.2, ge=0.0, le=1.0, description="the correlation below which the prior gets no weight")
    initial: float = Field(1.0, ge=0.0, le=1.0, description="w until r is defined (3 distinct predictions)")

    def weight(self, quality: PriorQuality) -> float:
        """r − w0 clipped to [0, 1]; `initial` while r is undefined."""
        if quality.r is None:
            return self.initial
        return min(1.0, max(0.0, quality.r - self.w0))


class LearnedWeight(BaseModel):
    """w fitted with the GP's other hyperparameters by marginal likelihood: m′(x) = w·m(x) + c, w in
    [0, 1] and the constant c free (not (1 − w)·c), so a prior's scale and its offset are learned
    apart. A Normal(1, `spread`) hyperprior on w trusts the prior's own scale until the data say
    otherwise; w is `initial` until the first fit.

    The marginal likelihood alone cannot recognize a prior that is nearly flat where the run measures:
    w then changes the fit by almost nothing and the hyperprior holds it at 1, while the prior's wrong
    optima still seed the acquisition (imperfect-priors: the poor variant, in-run r −0.18, kept w = 1).
    So from `drop_from` observations on, a prior whose in-run r is at or below `drop_at` is dropped
    (w = 0: the constant prior's GP, no prior-optimum starts) until r rises above it: the paper's
    correlation-adaptive rule as a gate."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["learned"] = "learned"
    spread: float = Field(0.5, gt=0.0, description="standard deviation of w's Normal(1, spread) hyperprior")
    initial: float = Field(1.0, ge=0.0, le=1.0, description="w until the first fit")
    drop_at: float | None = Field(
        0.0, ge=-1.0, lt=1.0,
        description="the in-run correlation r at or below which the prior is dropped (w = 0); null: never",
    )
    drop_from: int = Field(
        10, ge=3, description="the number of observations from which a low r drops the prior: on fewer, r is too "
        "noisy (on its first 3 points the fair variant, in-run r 0.35-0.48, read r <= 0 in 16 runs of 100)",
    )

    def dropped(self, quality: PriorQuality) -> bool:
        """Whether the prior's track record drops it: `drop_from` observations or more, r at or below `drop_at`."""
        return (self.drop_at is not None and quality.step >= self.drop_from
                and quality.r is not None and quality.r <= self.drop_at)

    def weight(self, quality: PriorQuality) -> float:
        """0 while dropped, else `initial`: once fitted, the learned w replaces it (see gp.weight_in_mean)."""
        return 0.0 if self.dropped(quality) else self.initial


WeightPolicy = Annotated[
    FixedWeight | LinearFlattening | CorrelationAdaptive | LearnedWeight, Field(discriminator="kind")
]
