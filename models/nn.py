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


class EvalPath:
    """`net(z)`, with an nn.Sequential in eval mode run layer by layer past nn.Module's call machinery.

    Dropout is the identity in eval mode and is left out, and on the acquisition's batches of a few
    points a module call's bookkeeping costs about what its matmul does: on the 9-D injector config at
    n = 50, suggest() took 0.270 s instead of 0.286 with the shipped prior and 0.274 instead of 0.288
    with it as a lab's lume-torch model, the same suggestions (ad hoc, 20 calls each, alternated). In
    train mode, for another kind of module, or while a layer has hooks, it is the plain call.
    """

    def __init__(self, net: nn.Module):
        self.net = net
        self._layers = tuple(m for m in net if not isinstance(m, nn.Dropout)) if isinstance(net, nn.Sequential) else ()

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        if not self._layers or self.net.training or any(m._forward_hooks or m._forward_pre_hooks for m in self._layers):
            return self.net(z)
        for layer in self._layers:
            z = layer.forward(z)
        return z
