"""Network architectures of Heron's surrogates, described by a spec so that saved models rebuild."""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn


class Exp(nn.Module):
    """exp as an output activation: the network learns log y, for outputs spanning decades (beam sizes)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.exp(x)


_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "elu": nn.ELU, "tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid, "exp": Exp,
}


class MLPSpec(BaseModel):
    """A fully connected network: hidden widths, activation, dropout after chosen hidden layers."""

    model_config = ConfigDict(frozen=True)

    n_inputs: int = Field(gt=0)
    n_outputs: int = Field(gt=0)
    hidden: tuple[int, ...]
    activation: Literal["elu", "tanh", "relu"] = "elu"
    dropout: float = Field(0.0, ge=0.0, lt=1.0)
    dropout_after: tuple[int, ...] = ()  # 1-based indices of hidden layers followed by dropout
    output_activation: Literal["sigmoid", "exp"] | None = None


class MLP(nn.Sequential):
    """An MLPSpec's network: nn.Sequential's layers and state dict, with the dropout layers skipped in
    eval mode, where they are identities. An engine step evaluates the prior, forward and backward,
    about 130 times, and on the injector's network (6 dropouts among 26 layers) those identity calls
    cost a third of the time: 0.71 -> 0.45 ms per forward and backward (benchmarks/results/speed)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self:
            if self.training or not isinstance(layer, nn.Dropout):
                x = layer(x)
        return x


def build_mlp(spec: MLPSpec) -> MLP:
    layers: list[nn.Module] = []
    width = spec.n_inputs
    for i, h in enumerate(spec.hidden, start=1):
        layers += [nn.Linear(width, h), _ACTIVATIONS[spec.activation]()]
        if spec.dropout > 0 and i in spec.dropout_after:
            layers.append(nn.Dropout(spec.dropout))
        width = h
    layers.append(nn.Linear(width, spec.n_outputs))
    if spec.output_activation:
        layers.append(_ACTIVATIONS[spec.output_activation]())
    return MLP(*layers)
