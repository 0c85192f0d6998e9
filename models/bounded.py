"""A named scalar with a unit and a range: what machine models' channels and runs' variables share.

No torch here: run configs and the daemon's run-control PVs use these without loading the models.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Bounded(BaseModel):
    """A named scalar with a unit and a range [low, high]: what a model's channels and a run's
    variables (service.problem.Variable) have in common. low == high means the value is fixed."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(min_length=1)
    unit: str = Field("", description="the unit, e.g. kG (shown as EGU)")
    low: float = Field(description="lower bound")
    high: float = Field(description="upper bound")

    @model_validator(mode="after")
    def _ordered(self) -> Bounded:
        if self.low > self.high:
            raise ValueError(f"low {self.low} > high {self.high}")
        return self

    @property
    def fixed(self) -> bool:
        return self.low == self.high


class Channel(Bounded):
    """One scalar input or output of a machine model, named as the control system names it. Its range
    may be unbounded (±inf) where a model does not say; its default lies in the range. A `read_only`
    input stays at its default (lume-torch's read-only variables): no tuner or IOC client sets it."""

    default: float
    description: str = ""
    read_only: bool = False

    @model_validator(mode="after")
    def _default_in_range(self) -> Channel:
        if not self.low <= self.default <= self.high:
            raise ValueError(f"default {self.default} is outside the range [{self.low}, {self.high}]")
        return self
