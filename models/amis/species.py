"""Ion species and the beams they arrive with at the AMIS line's entrance.

The two species differ in magnetic rigidity (so the same currents focus them differently) and in the
beam the linac hands over (Twiss parameters, emittance, centroid and current), so a model of one is
a good but imperfect model of the other, as 14N and 16O were at ATLAS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

ATOMIC_MASS_MEV = 931.494  # u·c², the ion's mass taken as A·u (binding and electrons left out)
C_MEV_PER_TM = 299.792458  # p [MeV/c] = 299.79 · q · Bρ [T·m]


@dataclass(frozen=True)
class Plane:
    beta: float  # m
    alpha: float  # > 0: converging
    emittance: float  # m·rad, rms geometric


@dataclass(frozen=True)
class Species:
    name: str
    mass_number: int
    charge_state: int
    energy_per_nucleon: float  # MeV/u
    current: float  # enA (electrical) arriving at the entrance collimator
    x: Plane
    y: Plane
    centroid: tuple[float, float, float, float]  # (x m, x' rad, y m, y' rad)

    @property
    def rigidity(self) -> float:
        """Bρ in T·m."""
        gamma = 1.0 + self.energy_per_nucleon / ATOMIC_MASS_MEV
        p_per_nucleon = ATOMIC_MASS_MEV * math.sqrt(gamma * gamma - 1.0)
        return self.mass_number * p_per_nucleon / (C_MEV_PER_TM * self.charge_state)

    def particles(self, n: int, seed: int) -> torch.Tensor:
        """``[n, 4]`` Gaussian macro-particles matched to this beam's Twiss parameters, seeded."""
        g = torch.Generator().manual_seed(seed)
        z = torch.randn(n, 4, generator=g, dtype=torch.float64)
        columns = []
        for i, plane in enumerate((self.x, self.y)):
            u, v = z[:, 2 * i], z[:, 2 * i + 1]
            pos = math.sqrt(plane.emittance * plane.beta) * u
            ang = math.sqrt(plane.emittance / plane.beta) * (v - plane.alpha * u)
            columns += [pos, ang]
        return torch.stack(columns, dim=-1) + torch.tensor(self.centroid, dtype=torch.float64)


SPECIES: dict[str, Species] = {
    "14N": Species(
        name="14N",
        mass_number=14,
        charge_state=5,
        energy_per_nucleon=1.5,
        current=120.0,
        x=Plane(beta=0.10, alpha=-0.3, emittance=1.5e-6),
        y=Plane(beta=0.12, alpha=-0.2, emittance=1.3e-6),
        centroid=(0.6e-3, 0.25e-3, -0.4e-3, 0.0),
    ),
    "16O": Species(
        name="16O",
        mass_number=16,
        charge_state=6,
        energy_per_nucleon=1.5,
        current=85.0,
        x=Plane(beta=0.12, alpha=-0.2, emittance=1.8e-6),
        y=Plane(beta=0.10, alpha=-0.4, emittance=1.6e-6),
        centroid=(-0.5e-3, 0.0, 0.5e-3, 0.3e-3),
    ),
}
