"""What every machine model in Heron is: a torch module from PV-unit inputs to PV-unit outputs.

Simulators, trained surrogates, calibrated surrogates and models loaded from other labs all share
this interface, so the engine can use any of them as a prior mean and the simulated IOC can serve any
of them as a machine.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from models.bounded import Bounded, Channel

__all__ = ["Bounded", "Channel", "MachineModel"]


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
