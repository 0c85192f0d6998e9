"""The AMIS beam currents around a model that predicts transmission alone (as the shipped surrogate)."""

from __future__ import annotations

import torch

from models.amis.simulator import AMIS_OUTPUTS, AmisSimulator
from models.base import MachineModel


class WithBeamCurrents(MachineModel):
    """An AMIS model of transmission alone, completed with the beam currents that transmission is
    made of: FC1 (after the entrance collimator, upstream of every quadrupole, so a constant of the
    species' beam) and the target current, FC1 × transmission."""

    def __init__(self, model: MachineModel, fc1_current: float):
        super().__init__(model.inputs, AMIS_OUTPUTS)
        self.model = model
        self.fc1_current = fc1_current

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        transmission = self.model(x)[..., 0]
        fc1 = torch.full_like(transmission, self.fc1_current)
        return torch.stack([fc1, fc1 * transmission, transmission], dim=-1)


def with_beam_currents(model: MachineModel, species: str) -> MachineModel:
    """`model` with all of the AMIS outputs: a transmission-only model gets the species' beam currents."""
    if model.output_names == ["transmission"]:
        return WithBeamCurrents(model, AmisSimulator(species=species).fc1_current)
    return model
