"""The simulated machine of a benchmark run: a MachineModel evaluated in-process.

A campaign runs thousands of evaluations, so it calls the model directly instead of going through
the daemon's machine layer (settling, PV reads): what the benchmark compares is the optimizer, and the
model answers the same either way. Measurement noise, when a scenario asks for it, is relative Gaussian
noise on the measured outputs, drawn from the run's own seeded generator so that every prior of a run
sees the same noise sequence (common random numbers).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from models.base import MachineModel
from service.engine import ObjectivePrior


@dataclass(frozen=True)
class Measurement:
    objective: float
    inputs: torch.Tensor  # [n_inputs] every model input, PV units
    outputs: torch.Tensor  # [n_outputs] as measured (noise included)


class SimulatedMachine:
    def __init__(
        self,
        model: MachineModel,
        variable_names: Sequence[str],
        constants: Mapping[str, float],
        aliases: Mapping[str, str],
        expression: str,
        noise: float = 0.0,
        seed: int = 0,
    ):
        unknown = (set(variable_names) | set(constants)) - set(model.input_names)
        if unknown:
            raise KeyError(f"model has no inputs {sorted(unknown)}")
        self.model = model.eval()
        self.variable_names = tuple(variable_names)
        # The prior's own input filling and output aliasing, so machine and prior agree by construction.
        self._objective = ObjectivePrior(self.model, variable_names, constants, aliases, expression)
        self.columns = self._objective.variable_index
        self.noise = noise
        self._rng = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def true_objective(self, x: torch.Tensor) -> torch.Tensor:
        """Noise-free objective on a batch ``[..., n_variables]`` (for prior-accuracy tables)."""
        return self._objective(x)

    @torch.no_grad()
    def measure(self, setpoints: Mapping[str, float]) -> Measurement:
        x = torch.tensor([float(setpoints[n]) for n in self.variable_names], dtype=torch.float64)
        inputs = self._objective.full_inputs(x)
        outputs = self.model(inputs)
        if self.noise > 0:
            eps = torch.randn(outputs.shape, generator=self._rng, dtype=torch.float64)
            outputs = outputs * (1.0 + self.noise * eps)
        return Measurement(float(self._objective.objective_of(outputs)), inputs, outputs)
