"""A trained NN behind fixed affine transforms, in PV units on both sides.

The transforms play the part of lume-torch's input and output transformers:
``nn_input = (x - input_offset) / input_scale`` and ``y = nn_output * output_scale + output_offset``,
computed as lume-torch computes them (botorch's AffineInputTransform, in the network's precision), so
that the model exported for lume-torch gives the same numbers as Heron.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from models.base import Channel, MachineModel
from models.nn import EvalPath, MLPSpec, build_mlp


class SurrogateModel(MachineModel):
    input_offset: torch.Tensor
    input_scale: torch.Tensor
    output_offset: torch.Tensor
    output_scale: torch.Tensor

    def __init__(
        self,
        inputs: Sequence[Channel],
        outputs: Sequence[Channel],
        spec: MLPSpec,
        input_offset: torch.Tensor,
        input_scale: torch.Tensor,
        output_offset: torch.Tensor,
        output_scale: torch.Tensor,
    ):
        super().__init__(inputs, outputs)
        if (spec.n_inputs, spec.n_outputs) != (len(self.inputs), len(self.outputs)):
            raise ValueError(
                f"network {spec.n_inputs}→{spec.n_outputs} does not match {len(self.inputs)} inputs, "
                f"{len(self.outputs)} outputs"
            )
        self.spec = spec
        self.net = build_mlp(spec)
        self._run_net = EvalPath(self.net)
        for name, value, n in [
            ("input_offset", input_offset, spec.n_inputs),
            ("input_scale", input_scale, spec.n_inputs),
            ("output_offset", output_offset, spec.n_outputs),
            ("output_scale", output_scale, spec.n_outputs),
        ]:
            value = torch.as_tensor(value, dtype=torch.float64)
            if value.shape != (n,):
                raise ValueError(f"{name} has shape {tuple(value.shape)}, expected ({n},)")
            self.register_buffer(name, value)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dtype = next(self.net.parameters()).dtype
        z = (x.to(dtype) - self.input_offset.to(dtype)) / self.input_scale.to(dtype)
        y = self.output_scale.to(dtype) * self._run_net(z) + self.output_offset.to(dtype)
        return y.to(torch.float64)
