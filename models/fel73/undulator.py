"""The undulator's natural focusing: the periodic (matched) Twiss of its FODO cell, from Cheetah's maps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cheetah
import torch

from models.fel73.lattice import DTYPE, E_UNDULATOR, undulator_cell


def periodic_twiss(m: torch.Tensor) -> tuple[float, float]:
    """(β, α) repeated by the one-cell 2×2 map ``m``; raises if the cell is unstable."""
    m = m / m.det().sqrt()  # the normalized map, should the cell change the energy
    cos_mu = float(m[0, 0] + m[1, 1]) / 2
    if abs(cos_mu) >= 1:
        raise ValueError(f"cell is unstable: cos μ = {cos_mu:.4f}")
    sin_mu = math.copysign(math.sqrt(1 - cos_mu**2), float(m[0, 1]))
    return float(m[0, 1]) / sin_mu, float(m[0, 0] - m[1, 1]) / (2 * sin_mu)


@dataclass(frozen=True)
class UndulatorOptics:
    """Matched Twiss at the undulator entrance, and the mean and largest β over a cell, per plane (x, y)."""

    beta0: tuple[float, float]
    alpha0: tuple[float, float]
    beta_mean: tuple[float, float]
    beta_max: tuple[float, float]
    phase_advance_deg: tuple[float, float]


def undulator_optics(pieces: int = 34) -> UndulatorOptics:
    species = cheetah.Species("electron")
    energy = torch.tensor(E_UNDULATOR, dtype=DTYPE)
    maps = [e.first_order_transfer_map(energy, species) for e in undulator_cell(pieces)]
    lengths = [float(e.length) for e in undulator_cell(pieces)]
    cell = torch.eye(7, dtype=DTYPE)
    for m in maps:
        cell = m @ cell
    beta0, alpha0, mean, peak, mu = [], [], [], [], []
    for rows in (slice(0, 2), slice(2, 4)):
        b0, a0 = periodic_twiss(cell[rows, rows])
        sigma = torch.tensor([[b0, -a0], [-a0, (1 + a0**2) / b0]], dtype=DTYPE)
        betas = [b0]
        for m in maps:
            sigma = m[rows, rows] @ sigma @ m[rows, rows].T
            betas.append(float(sigma[0, 0]))
        # trapezoidal mean of β over s
        total = sum(lengths)
        weighted = sum(0.5 * (betas[i] + betas[i + 1]) * lengths[i] for i in range(len(lengths)))
        beta0.append(b0)
        alpha0.append(a0)
        mean.append(weighted / total)
        peak.append(max(betas))
        mu.append(math.degrees(math.acos(float(cell[rows, rows].trace()) / 2)))
    def pair(values: list[float]) -> tuple[float, float]:
        return values[0], values[1]

    return UndulatorOptics(pair(beta0), pair(alpha0), pair(mean), pair(peak), pair(mu))
