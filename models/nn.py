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


def build_mlp(spec: MLPSpec) -> nn.Sequential:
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
    return nn.Sequential(*layers)
