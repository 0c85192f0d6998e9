"""What every machine model in Heron is: a torch module from PV-unit inputs to PV-unit outputs.

Simulators, trained surrogates, calibrated surrogates and models loaded from other labs all share
this interface, so the engine can use any of them as a prior mean and the simulated IOC can serve any
of them as a machine.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn


class Bounded(BaseModel):
    """A named scalar with a unit and a range [low, high]: what a model's channels and a run's
    variables (service.problem.Variable) have in common. low == high means the value is fixed."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(min_length=1)
    unit: str = ""
    low: float
    high: float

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


class MachineModel(nn.Module):
    """Maps ``[..., len(inputs)]`` in the inputs' units to ``[..., len(outputs)]`` in the outputs' units."""

    def __init__(self, inputs: Sequence[Channel], outputs: Sequence[Channel]):
        super().__init__()
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)

    @property
    def input_names(self) -> list[str]:
        return [c.name for c in self.inputs]

    @property
    def output_names(self) -> list[str]:
        return [c.name for c in self.outputs]

    def defaults(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        return torch.tensor([c.default for c in self.inputs], dtype=dtype)

    def evaluate(self, values: Mapping[str, float | torch.Tensor]) -> dict[str, torch.Tensor]:
        """Evaluate by name; inputs not given take their defaults. Values may be batched alike."""
        unknown = set(values) - set(self.input_names)
        if unknown:
            raise KeyError(f"unknown inputs {sorted(unknown)}; this model takes {self.input_names}")
        columns = [torch.as_tensor(values.get(c.name, c.default), dtype=torch.float64) for c in self.inputs]
        x = torch.stack(torch.broadcast_tensors(*columns), dim=-1)
        with torch.no_grad():
            y = self(x)
        return {name: y[..., i] for i, name in enumerate(self.output_names)}
