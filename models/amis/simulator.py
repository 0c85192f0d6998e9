"""The AMIS simulator: quadrupole currents in, beam currents and transmission out."""

from __future__ import annotations

import torch

from models.amis.beamline import Aperture, Drift, Element, Quad, track
from models.amis.species import SPECIES, Species
from models.base import Channel, MachineModel

# Triplet Q1-Q3 (F D F) after the entrance, doublet Q4-Q5 (D F) before the target.
_QUAD = dict(radius=0.025, tesla_per_metre_per_amp=0.05)
LATTICE: tuple[Element, ...] = (
    Aperture("entrance collimator", 0.008),  # FC1 reads what passes it
    Drift(0.6, 0.05),
    Quad("Q1", 0.25, polarity=+1, remanence=0.02, offset=(0.3e-3, -0.2e-3), **_QUAD),
    Drift(0.15, 0.05),
    Quad("Q2", 0.40, polarity=-1, remanence=0.02, offset=(-0.2e-3, 0.1e-3), **_QUAD),
    Drift(0.15, 0.05),
    Quad("Q3", 0.25, polarity=+1, remanence=0.02, offset=(0.1e-3, 0.3e-3), **_QUAD),
    Drift(2.3, 0.03),
    Aperture("mid-line slit", 0.012),
    Drift(2.3, 0.03),
    Quad("Q4", 0.30, polarity=-1, remanence=0.02, offset=(-0.3e-3, 0.0), **_QUAD),
    Drift(0.2, 0.05),
    Quad("Q5", 0.30, polarity=+1, remanence=0.02, offset=(0.2e-3, -0.3e-3), **_QUAD),
    Drift(2.5, 0.03),
    Aperture("target collimator", 0.005),
)
QUADS = tuple(e for e in LATTICE if isinstance(e, Quad))
MAX_CURRENT = 100.0  # A

AMIS_INPUTS: tuple[Channel, ...] = tuple(
    Channel(
        name=f"AMIS:{q.name}:CURRENT",
        unit="A",
        low=0.0,
        high=MAX_CURRENT,
        default=MAX_CURRENT / 2,
        description=f"{'triplet' if i < 3 else 'doublet'} quadrupole {q.name} current "
        f"({'focusing' if q.polarity > 0 else 'defocusing'} in x)",
    )
    for i, q in enumerate(QUADS)
)
AMIS_OUTPUTS: tuple[Channel, ...] = (
    Channel(name="AMIS:FC1:CURRENT", unit="enA", low=0.0, high=200.0, default=0.0,
            description="Faraday cup after the entrance collimator, upstream of the triplet"),
    Channel(name="AMIS:TGT:CURRENT", unit="enA", low=0.0, high=200.0, default=0.0,
            description="beam current on the target"),
    Channel(name="transmission", unit="", low=0.0, high=1.0, default=0.0,
            description="target current / FC1 current"),
)


class AmisSimulator(MachineModel):
    """Tracks a fixed, seeded ensemble of ``n_particles`` macro-particles of ``species``.

    The ensemble is drawn once per instance, so transmission is a deterministic function of the
    currents (a measurement adds noise elsewhere). Its resolution is 1 / (particles past the
    entrance collimator). A count of particles is piecewise constant, so the simulator gives no
    gradient; the surrogate does.
    """

    particles: torch.Tensor  # [n, 4] the ensemble past the entrance collimator

    def __init__(self, species: str = "14N", n_particles: int = 4000, seed: int = 0, chunk: int = 1024):
        if species not in SPECIES:
            raise ValueError(f"species {species!r} unknown; choose one of {sorted(SPECIES)}")
        super().__init__(AMIS_INPUTS, AMIS_OUTPUTS)
        self.species: Species = SPECIES[species]
        particles = self.species.particles(n_particles, seed)
        entrance = LATTICE[0]
        inside = particles[:, 0] ** 2 + particles[:, 2] ** 2 < entrance.radius**2
        # Only what passes the entrance collimator is tracked: it is what FC1 measures.
        self.register_buffer("particles", particles[inside])
        self.fc1_current = self.species.current * float(inside.double().mean())
        self.chunk = chunk

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-1]
        currents = x.detach().reshape(-1, len(self.inputs)).to(torch.float64)
        parts = [track(self.particles, self.species.rigidity, part, LATTICE[1:]) for part in currents.split(self.chunk)]
        transmission = torch.cat([alive.double().mean(-1) for alive in parts]) if parts else currents.new_zeros(0)
        fc1 = torch.full_like(transmission, self.fc1_current)
        y = torch.stack([fc1, fc1 * transmission, transmission], dim=-1)
        return y.reshape(*batch, len(self.outputs))
