"""The fel73 machine: 73 quad settings (kG) → FEL pulse energy (mJ) and beam diagnostics.

The beam's transverse covariance is carried from the injector exit to the undulator entrance
(transport.py, on Cheetah's maps of lattice.py). There, per plane, its emittance ε (grown by the
chromatic kicks of the quads) and its mismatch Bmag to the undulator's natural focusing (its
periodic FODO Twiss, undulator.py) give the effective emittance ε·Bmag, the emittance of the matched
beam a mismatched one filaments into. The FEL (fel.py, Ming Xie) sees a round beam of that
effective emittance (geometric mean of x and y) and the matched mean β of the undulator. Charge
outside an aperture is lost: upstream (transport.py), and in the undulator chamber, where a
mismatched beam's envelope swells to ε β_max (Bmag + √(Bmag² − 1)). The lost fraction lowers the
peak current. Bunch charge, peak current and slice energy spread at the undulator are fixed
parameters (longitudinal dynamics are not modelled; README.md).
"""

from __future__ import annotations

import math

import torch

from models.base import MachineModel
from models.fel73.channels import FEL73_INPUTS, OUTPUT_NAMES, OUTPUT_SPECS, output_channels
from models.fel73.fel import Undulator, ming_xie, power_at
from models.fel73.lattice import (
    DTYPE,
    E_UNDULATOR,
    UNDULATOR_APERTURE,
    UNDULATOR_K,
    UNDULATOR_PERIOD,
    UNDULATOR_SEGMENT_LENGTH,
    UNDULATOR_SEGMENTS,
    build_lattice,
    entrance_beam,
)
from models.fel73.transport import Transport, bmag, twiss
from models.fel73.undulator import undulator_optics

BUNCH_CHARGE = 250e-12  # C
PEAK_CURRENT = 3000.0  # A, after BC2
SLICE_ENERGY_SPREAD = 1.4e6 / E_UNDULATOR  # relative rms, with the laser heater on


class Fel73Simulator(MachineModel):
    """Batched over ``[..., 73]`` settings, differentiable, float64."""

    beta0: torch.Tensor  # the undulator's matched Twiss and largest β per plane, and the chamber half-widths
    alpha0: torch.Tensor
    beta_max: torch.Tensor
    chamber: torch.Tensor

    def __init__(self) -> None:
        elements, sections, quads = build_lattice()
        transport = Transport(elements, sections, quads, entrance_beam())
        optics = undulator_optics()
        # placeholder defaults (each range's low end) until the design is computed, below
        super().__init__(FEL73_INPUTS, output_channels({spec[0]: spec[2] for spec in OUTPUT_SPECS}))
        self.transport = transport
        self.optics = optics
        self.undulator = Undulator(UNDULATOR_PERIOD, UNDULATOR_K, UNDULATOR_SEGMENTS * UNDULATOR_SEGMENT_LENGTH)
        self.register_buffer("beta0", torch.tensor(optics.beta0, dtype=DTYPE))
        self.register_buffer("alpha0", torch.tensor(optics.alpha0, dtype=DTYPE))
        self.register_buffer("beta_max", torch.tensor(optics.beta_max, dtype=DTYPE))
        self.register_buffer("chamber", torch.tensor(UNDULATOR_APERTURE, dtype=DTYPE))
        self.beta_mean = math.sqrt(optics.beta_mean[0] * optics.beta_mean[1])
        design = self(self.defaults())
        self.outputs = output_channels(dict(zip(OUTPUT_NAMES, design.tolist())))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-1]
        settings = x.reshape(-1, len(self.inputs)).to(DTYPE)
        sigma, transmission = self.transport(settings)
        emittance, _, _, _ = twiss(sigma)  # [B, 2]
        mismatch = bmag(sigma, self.beta0, self.alpha0)
        effective = emittance * mismatch
        envelope = (emittance * self.beta_max * (mismatch + (mismatch**2 - 1).clamp_min(1e-12).sqrt())).sqrt()
        transmission = torch.minimum(transmission, torch.erf(self.chamber / (math.sqrt(2) * envelope)).prod(-1))
        current = PEAK_CURRENT * transmission
        emittance_round = (effective[:, 0] * effective[:, 1]).sqrt()
        size_round = (emittance_round * self.beta_mean).sqrt()
        fel = ming_xie(self.undulator, self.transport.final_energy, current, size_round, emittance_round,
                       torch.full_like(size_round, self.beta_mean), SLICE_ENERGY_SPREAD)
        power = power_at(self.undulator.length, fel["gain_length"], fel["saturation_power"], fel["noise_power"])
        pulse_energy_mj = power * (BUNCH_CHARGE / PEAK_CURRENT) * 1e3
        size_um = sigma[:, :, 0, 0].sqrt() * 1e6
        y = torch.stack([pulse_energy_mj, size_um[:, 0], size_um[:, 1], mismatch[:, 0], mismatch[:, 1],
                         fel["gain_length"], fel["saturation_length"], fel["saturation_power"] * 1e-9,
                         transmission], dim=-1)
        return y.reshape(*batch, len(OUTPUT_NAMES))
