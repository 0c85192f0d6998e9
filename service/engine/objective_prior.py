"""A prior built from a machine model: variables feed its inputs, an expression combines its outputs.

For the LCLS injector the model predicts beam sizes and the objective is
f = sqrt(sx**2 + sy**2) + abs(sx - sy) with sx, sy aliases of the two OTR outputs.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import torch
from torch import Tensor, nn

from models.base import MachineModel
from service.expression import Expression


class ObjectivePrior(nn.Module):
    """Maps `[..., len(variable_names)]` in physical units to the objective `[...]`.

    Model inputs named like a variable take that variable; `constants` fill others; the rest take
    the model's defaults. `aliases` maps expression names to model output names.
    """

    base_input: Tensor  # [n_model_inputs]: defaults, with the constants in
    variable_index: Tensor  # [n_variables]: the model input of each variable

    def __init__(
        self,
        model: MachineModel,
        variable_names: Sequence[str],
        constants: Mapping[str, float],
        aliases: Mapping[str, str],
        expression: str,
    ):
        super().__init__()
        inputs, outputs = list(model.input_names), list(model.output_names)
        self.model = model
        self.variable_names = tuple(variable_names)
        _require_known("variable", self.variable_names, inputs, "inputs")
        _require_known("constant", constants, inputs, "inputs")
        _require_known("alias target", aliases.values(), outputs, "outputs")
        both = sorted(set(self.variable_names) & set(constants))
        if both:
            raise ValueError(f"{both} given both as variables and as constants")
        self.expression = Expression(expression, aliases)
        self._output_index = {alias: outputs.index(name) for alias, name in aliases.items()}
        base = model.defaults(torch.float64).clone()
        for name, value in constants.items():
            base[inputs.index(name)] = float(value)
        self.register_buffer("base_input", base)
        self.register_buffer("variable_index", torch.tensor([inputs.index(n) for n in self.variable_names]))
        # In its model's mode (a loaded model is in eval): the engine then has no modes to switch per call.
        self.training = model.training

    def forward(self, x: Tensor) -> Tensor:
        """The objective `[...]` at `x` `[..., n_variables]` (physical units)."""
        return self.objective_of(self.model(self.full_inputs(x)))

    def full_inputs(self, x: Tensor) -> Tensor:
        """``[..., n_variables]`` → ``[..., n_model_inputs]``: constants and defaults fill the rest."""
        if x.shape[-1] != len(self.variable_names):
            raise ValueError(f"expected {len(self.variable_names)} variables in the last dimension, got {x.shape[-1]}")
        full = self.base_input.expand(*x.shape[:-1], -1).clone()
        full[..., self.variable_index] = x.to(full.dtype)
        return full

    def objective_of(self, outputs: Tensor) -> Tensor:
        """The expression over the model outputs ``[..., n_model_outputs]``."""
        return self.expression({alias: outputs[..., i] for alias, i in self._output_index.items()})


def _require_known(kind: str, names: Iterable[str], known: list[str], where: str) -> None:
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise ValueError(f"{kind} names {unknown} are not model {where}; the model has {known}")
