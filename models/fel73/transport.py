"""Batched linear transport of the beam's transverse covariance through the fel73 lattice.

The fixed parts of the line (drifts, cavities, bends: everything between two tunable quads) are
Cheetah's own first-order transfer maps, multiplied once at construction at the design energy of
each element (cavities change it). Only the 73 quads change from one setting to the next; their
thick-lens maps are computed here, batched over settings, and the covariance is carried through
block, quad, block, … . Cheetah's ``Segment.track`` of a ``ParameterBeam`` gives the same covariance
(tests/models/test_fel73.py) but builds every element's map for every call (README.md: timings).

x and y do not couple anywhere (no skew elements; the chicanes close their dispersion, checked at
construction), so the covariance is kept per plane: ``[..., 2 planes, 2, 2]`` over (u, u').

Two effects beyond linear optics make a badly focused beam lose quality on its way, even where later
quads would rematch it:

* Chromatic kicks: a quad of integrated strength kL, seen by a beam of rms relative energy spread
  σδ, adds (kL σδ)² ⟨u²⟩ to ⟨u'²⟩ (thin-lens focusing error, uncorrelated with u); the emittance grows
  by √(1 + (β kL σδ)²). σδ is the projected (chirp) spread of lattice.ENERGY_SPREAD_EV.
* Apertures: the fraction of a Gaussian beam inside the half-widths (a_x, a_y) is
  erf(a_x / √2σx) · erf(a_y / √2σy), evaluated at the entrance and exit of every quad (the beam is
  largest there in a FODO, and σ² is convex in a drift). The transmission is the smallest of these.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import cheetah
import torch
from torch import nn

from models.fel73.lattice import C_LIGHT, DTYPE, ENERGY_SPREAD_EV, MC2_EV, QuadSpec

_SMALL_U = 1e-6


def quad_plane_map(k: torch.Tensor, length: float | torch.Tensor) -> torch.Tensor:
    """``[..., 2, 2]`` map of a thick quad of strength ``k`` (1/m², > 0 focuses this plane), any sign of k.

    C and S/L are entire functions of u = kL², evaluated by their Taylor series near u = 0, so the
    map and its gradient are finite everywhere, including k = 0.
    """
    u = k * length**2
    a = u.abs().clamp_min(_SMALL_U).sqrt()
    focusing = u > 0
    small = u.abs() < _SMALL_U
    c = torch.where(small, 1 - u / 2 + u**2 / 24, torch.where(focusing, a.cos(), a.cosh()))
    s_over_l = torch.where(small, 1 - u / 6 + u**2 / 120, torch.where(focusing, a.sin(), a.sinh()) / a)
    s = s_over_l * length
    row0 = torch.stack([c, s], dim=-1)
    row1 = torch.stack([-k * s, c], dim=-1)
    return torch.stack([row0, row1], dim=-2)


def twiss(sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Emittance, β, α, γ of ``[..., 2, 2]`` covariances."""
    emittance = (sigma[..., 0, 0] * sigma[..., 1, 1] - sigma[..., 0, 1] ** 2).clamp_min(1e-300).sqrt()
    return emittance, sigma[..., 0, 0] / emittance, -sigma[..., 0, 1] / emittance, sigma[..., 1, 1] / emittance


def bmag(sigma: torch.Tensor, beta0: torch.Tensor, alpha0: torch.Tensor) -> torch.Tensor:
    """Mismatch parameter ½(βγ₀ − 2αα₀ + γβ₀) ≥ 1 of covariances against the Twiss (β₀, α₀)."""
    _, beta, alpha, gamma = twiss(sigma)
    gamma0 = (1 + alpha0**2) / beta0
    return 0.5 * (beta * gamma0 - 2 * alpha * alpha0 + gamma * beta0)


def _planes(m7: torch.Tensor) -> torch.Tensor:
    """The x and y 2×2 blocks of a Cheetah 7×7 map, ``[2, 2, 2]``."""
    return torch.stack([m7[0:2, 0:2], m7[2:4, 2:4]])


def _cov_planes(cov7: torch.Tensor) -> torch.Tensor:
    return torch.stack([cov7[..., 0:2, 0:2], cov7[..., 2:4, 2:4]], dim=-3)


@dataclass(frozen=True)
class Checkpoint:
    """Where the beam is checked: its position, the aperture there, and its plane's design energy."""

    s: float
    aperture: tuple[float, float]
    energy: float


class Transport(nn.Module):
    """Carries the entrance beam's covariance to the end of ``elements`` for a batch of quad strengths."""

    # registered in __init__
    blocks: torch.Tensor
    sigma0: torch.Tensor
    rigidity: torch.Tensor
    lengths: torch.Tensor
    energy_spread: torch.Tensor
    quad_apertures: torch.Tensor
    block_apertures: torch.Tensor

    def __init__(self, elements: list[cheetah.Element], sections: list[str], quads: tuple[QuadSpec, ...],
                 beam: cheetah.ParameterBeam):
        super().__init__()
        quad_names = {q.name for q in quads}
        species = beam.species
        blocks: list[torch.Tensor] = []
        block = torch.eye(7, dtype=DTYPE)
        block_aperture = [math.inf, math.inf]
        block_start = 0.0
        starts, ends = _section_extents(elements, sections)
        rigidity, spread, quad_aperture, lengths, energies = [], [], [], [], []
        checkpoints: list[Checkpoint] = []
        s = 0.0
        tracked = beam
        for element, section in zip(elements, sections):
            aperture = element.metadata["aperture"]
            energy = float(tracked.energy)
            if element.metadata.get("pv") in quad_names:
                blocks.append(self._checked(block, block_start, s))
                # block exit = quad entrance
                checkpoints.append(Checkpoint(s, (block_aperture[0], block_aperture[1]), energy))
                momentum = math.sqrt(energy**2 - MC2_EV**2)
                rigidity.append(momentum / C_LIGHT)
                spread.append(_spread_at(section, s + float(element.length) / 2, starts, ends) / energy)
                quad_aperture.append(aperture)
                lengths.append(float(element.length))
                energies.append(energy)
                block, block_aperture = torch.eye(7, dtype=DTYPE), list(aperture)
                block_start = s + float(element.length)
            else:
                block = element.first_order_transfer_map(tracked.energy, species) @ block
                block_aperture = [min(a, b) for a, b in zip(block_aperture, aperture)]
            tracked = element.track(tracked)
            s += float(element.length)
        blocks.append(self._checked(block, block_start, s))
        checkpoints.append(Checkpoint(s, (block_aperture[0], block_aperture[1]), float(tracked.energy)))
        self.checkpoints = tuple(checkpoints)
        self.quad_energies = tuple(energies)
        self.final_energy = float(tracked.energy)
        self.length = s
        self.register_buffer("blocks", torch.stack(blocks))  # [n_quads + 1, 2, 2, 2]
        self.register_buffer("sigma0", _cov_planes(beam.cov))  # [2, 2, 2]
        self.register_buffer("rigidity", torch.tensor(rigidity, dtype=DTYPE))  # T·m at each quad
        self.register_buffer("lengths", torch.tensor(lengths, dtype=DTYPE))
        self.register_buffer("energy_spread", torch.tensor(spread, dtype=DTYPE))  # relative, projected
        self.register_buffer("quad_apertures", torch.tensor(quad_aperture, dtype=DTYPE))  # [n_quads, 2]
        self.register_buffer("block_apertures", torch.tensor([c.aperture for c in checkpoints], dtype=DTYPE))

    @staticmethod
    def _checked(block: torch.Tensor, start: float, end: float, tolerance: float = 1e-9) -> torch.Tensor:
        coupling = max(block[0:2, 2:6].abs().max(), block[2:4, [0, 1, 4, 5]].abs().max(),
                       block[4:6, 0:4].abs().max())
        if coupling > tolerance:
            raise ValueError(f"lattice block from s = {start:.2f} m to {end:.2f} m couples the planes "
                             f"or leaves dispersion ({float(coupling):.2e}); this transport assumes neither")
        return _planes(block)

    def k1(self, bctrl_kg: torch.Tensor) -> torch.Tensor:
        """Quad strengths (1/m²) from integrated gradients in kG: k = 0.1 T/kG · B'L / (Bρ L)."""
        return 0.1 * bctrl_kg / (self.rigidity * self.lengths)

    def forward(self, bctrl_kg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """For ``[B, n_quads]`` settings (kG): the exit covariance ``[B, 2, 2, 2]`` and the transmission ``[B]``."""
        sigma, transmission, _ = self._propagate(bctrl_kg, record=False)
        return sigma, transmission

    def along(self, bctrl_kg: torch.Tensor, points: int | None = None) -> torch.Tensor:
        """Covariances ``[B, points, 2, 2, 2]`` at the first ``points`` checkpoints (each quad's entrance,
        then the end of the line; all ``n_quads + 1`` by default)."""
        return torch.stack(self._propagate(bctrl_kg, record=True, points=points)[2], dim=-4)

    def _propagate(self, bctrl_kg: torch.Tensor, record: bool, points: int | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, list]:
        k = self.k1(bctrl_kg)
        sigma = self.sigma0.expand(*bctrl_kg.shape[:-1], 2, 2, 2)
        kick = torch.zeros(2, 2, dtype=DTYPE, device=k.device)
        kick[1, 1] = 1.0  # the chromatic kick adds to <u'^2> only
        transmissions, recorded = [], []
        for j in range(k.shape[-1] + 1):
            m = self.blocks[j]
            sigma = m @ sigma @ m.mT
            transmissions.append(_inside(sigma, self.block_apertures[j]))
            if record:
                recorded.append(sigma)
            if j == k.shape[-1] or len(recorded) == points:
                break
            transmissions.append(_inside(sigma, self.quad_apertures[j]))
            planes = torch.stack([quad_plane_map(k[..., j], self.lengths[j]),
                                  quad_plane_map(-k[..., j], self.lengths[j])], dim=-3)
            sigma = planes @ sigma @ planes.mT
            chromatic = (k[..., j] * self.lengths[j] * self.energy_spread[j]) ** 2
            sigma = sigma + (chromatic[..., None] * sigma[..., 0, 0])[..., None, None] * kick
            transmissions.append(_inside(sigma, self.quad_apertures[j]))
        return sigma, torch.stack(transmissions, dim=-1).amin(dim=-1), recorded


def _inside(sigma: torch.Tensor, aperture: torch.Tensor) -> torch.Tensor:
    """Fraction of a Gaussian beam inside a rectangular aperture of half-widths ``aperture`` (x, y)."""
    size = sigma[..., :, 0, 0].clamp_min(1e-300).sqrt()  # [..., 2]
    return torch.erf(aperture / (math.sqrt(2) * size)).prod(dim=-1)


def _section_extents(elements: list[cheetah.Element], sections: list[str]) -> tuple[dict, dict]:
    starts: dict[str, float] = {}
    ends: dict[str, float] = {}
    s = 0.0
    for element, section in zip(elements, sections):
        starts.setdefault(section, s)
        s += float(element.length)
        ends[section] = s
    return starts, ends


def _spread_at(section: str, s: float, starts: dict, ends: dict) -> float:
    """Projected rms energy spread (eV) at ``s``: linear within the section between its two knots."""
    first, last = ENERGY_SPREAD_EV[section]
    fraction = (s - starts[section]) / (ends[section] - starts[section])
    return first + fraction * (last - first)


def cheetah_covariance(elements: list[cheetah.Element], quads: tuple[QuadSpec, ...], transport: Transport,
                       beam: cheetah.ParameterBeam, bctrl_kg: torch.Tensor) -> torch.Tensor:
    """The reference: ``Segment.track`` of the entrance ``ParameterBeam`` through a copy of the lattice
    with the quads set to ``[B, n_quads]`` settings; the exit covariance ``[B, 2, 2, 2]``.

    No chromatic kicks here (Cheetah's linear maps have none): compare with a Transport whose
    ``energy_spread`` is zero.
    """
    names = [q.name for q in quads]
    strengths = transport.k1(bctrl_kg)
    copies = copy.deepcopy(elements)
    for element in copies:
        pv = element.metadata.get("pv")
        if pv in names:
            element.k1 = strengths[..., names.index(pv)]
    return _cov_planes(cheetah.Segment(copies).track(beam).cov)
