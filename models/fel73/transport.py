"""Batched linear transport of the beam's transverse covariance through the fel73 lattice.

The fixed parts of the line (drifts, cavities, bends: everything between two tunable quads) are
Cheetah's own first-order transfer maps, multiplied once at construction at the design energy of
each element (cavities change it). Only the 73 quads change from one setting to the next; their
thick-lens maps are computed here, batched over settings, and the covariance is carried through
block, quad, block, … . Cheetah's ``Segment.track`` of a ``ParameterBeam`` gives the same covariance
(tests/models/test_fel73.py) but builds every element's map for every call (README.md: timings).
The covariance's three moments per plane transform linearly, so every step is a 3 × 3 matrix and the
line a running product of them (``Transport._moments``), batched over settings and steps.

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
    check_apertures: torch.Tensor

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
        check_points, check_apertures = self._checks()
        self.check_points = check_points
        self.register_buffer("check_apertures", check_apertures)  # [3 n_quads + 1, 2]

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
        moments = self._moments(bctrl_kg)  # [B, 2, points, 3]
        sizes = moments[..., 0].clamp_min(1e-300).sqrt().transpose(-1, -2)  # [B, points, 2]
        # every aperture against the beam where it is checked (see _checks), as in a Gaussian beam
        inside = torch.erf(self.check_apertures / (math.sqrt(2) * sizes[..., self.check_points, :])).prod(-1)
        return _matrix(moments[..., -1, :]), inside.amin(dim=-1)

    def along(self, bctrl_kg: torch.Tensor, points: int | None = None) -> torch.Tensor:
        """Covariances ``[B, points, 2, 2, 2]`` at the first ``points`` checkpoints (each quad's entrance,
        then the end of the line; all ``n_quads + 1`` by default)."""
        entrances = self._moments(bctrl_kg)[..., ::2, :]  # [B, 2, n_quads + 1, 3]: before each quad, then the end
        return _matrix(entrances.transpose(-2, -3))[..., :points, :, :, :]

    def _moments(self, bctrl_kg: torch.Tensor) -> torch.Tensor:
        """(⟨u²⟩, ⟨uu'⟩, ⟨u'²⟩) per plane after every element of block, quad, block, …, block:
        ``[B, 2, 2 n_quads + 1, 3]``.

        Each block and each quad (with its chromatic kick) acts linearly on these three moments, as a
        3 × 3 matrix; the matrices of all 2 n_quads + 1 steps are built at once, batched, and applied
        by :func:`_running_product`.
        """
        k = self.k1(bctrl_kg)  # [B, n]
        n = k.shape[-1]
        quads = torch.stack([quad_plane_map(k, self.lengths), quad_plane_map(-k, self.lengths)], dim=-3)
        quad_steps = _moment_map(quads)  # [B, n, 2, 3, 3]
        # the kick after the quad: <u'^2> += (kL σδ)² <u²>, both planes, i.e. row 2 += c · row 0
        chromatic = (k * self.lengths * self.energy_spread) ** 2  # [B, n]
        kick = torch.zeros_like(quad_steps)
        kick[..., 2, :] = chromatic[..., None, None] * quad_steps[..., 0, :]
        quad_steps = quad_steps + kick
        blocks = _moment_map(self.blocks).expand(*k.shape[:-1], -1, -1, -1, -1)  # [B, n + 1, 2, 3, 3]
        steps = torch.cat([torch.stack([blocks[:, :n], quad_steps], dim=2).flatten(1, 2), blocks[:, n:]], dim=1)
        sigma0 = torch.stack([self.sigma0[:, 0, 0], self.sigma0[:, 0, 1], self.sigma0[:, 1, 1]], dim=-1)  # [2, 3]
        return _running_product(steps.transpose(1, 2), sigma0)

    def _checks(self) -> tuple[list[int], torch.Tensor]:
        """Where the apertures are checked: after each block against its tightest aperture and the next
        quad's bore, after each quad against its bore; the last block against its own."""
        points, apertures = [], []
        for j in range(len(self.lengths)):
            points += [2 * j, 2 * j, 2 * j + 1]
            apertures += [self.block_apertures[j], self.quad_apertures[j], self.quad_apertures[j]]
        points.append(2 * len(self.lengths))
        apertures.append(self.block_apertures[-1])
        return points, torch.stack(apertures)


SCAN_MAX_BATCH = 16  # measured: below this the prefix product is 2-7x faster than the loop; above it slower


def _running_product(steps: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """``start`` ``[2, 3]`` after each of the steps ``[B, 2, L, 3, 3]`` in turn: ``[B, 2, L, 3]``.

    A few settings at a time (the optimizers' line searches): a parallel prefix product, log₂ L
    batched matmuls instead of L small ones. Many (training data, raw samples): one matrix-vector
    product per step, since the prefix product's L log L tiny matmuls then cost more than the loop.
    Both give the same numbers to rounding.
    """
    if steps.shape[0] <= SCAN_MAX_BATCH:
        shift = 1
        while shift < steps.shape[-3]:  # Hillis-Steele: step i becomes the product of steps 0..i
            steps = torch.cat([steps[..., :shift, :, :], steps[..., shift:, :, :] @ steps[..., :-shift, :, :]], dim=-3)
            shift *= 2
        return (steps @ start[:, None, :, None]).squeeze(-1)
    moments = start.expand(*steps.shape[:2], 3)
    after = []
    for step in steps.unbind(-3):
        moments = (step @ moments[..., None]).squeeze(-1)
        after.append(moments)
    return torch.stack(after, dim=-2)


def _moment_map(m: torch.Tensor) -> torch.Tensor:
    """The 3 × 3 map of (⟨u²⟩, ⟨uu'⟩, ⟨u'²⟩) under ``[..., 2, 2]`` maps m (σ → m σ mᵀ)."""
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    rows = [torch.stack([a * a, 2 * a * b, b * b], dim=-1),
            torch.stack([a * c, a * d + b * c, b * d], dim=-1),
            torch.stack([c * c, 2 * c * d, d * d], dim=-1)]
    return torch.stack(rows, dim=-2)


def _matrix(moments: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` moments → ``[..., 2, 2]`` covariances."""
    s11, s12, s22 = moments.unbind(-1)
    return torch.stack([torch.stack([s11, s12], dim=-1), torch.stack([s12, s22], dim=-1)], dim=-2)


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
