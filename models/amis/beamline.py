"""The AMIS line's elements and the tracking of a macro-particle ensemble through them.

Linear transverse optics, one 4D phase-space vector (x, x', y, y') per particle, in metres and
radians. A particle is lost at the first place where it lies outside the aperture: at the end of
every element, and at the middle of every quadrupole, where a focused beam bulges most. (In a drift
``r²(s)`` is convex, so checking its two ends is exact.)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Drift:
    length: float  # m
    radius: float  # m, beam-pipe aperture


@dataclass(frozen=True)
class Quad:
    name: str
    length: float  # m, effective magnetic length
    radius: float  # m, bore aperture
    polarity: int  # +1 focuses x (and defocuses y) for positive current
    tesla_per_metre_per_amp: float  # excitation slope of the linear calibration
    remanence: float  # T/m at zero current (residual field, same sign as polarity)
    offset: tuple[float, float] = (0.0, 0.0)  # m, magnetic centre (dx, dy) relative to the line

    def gradient(self, current: torch.Tensor) -> torch.Tensor:
        """Gradient in T/m from current in A: the linear calibration current → gradient."""
        return self.polarity * (self.tesla_per_metre_per_amp * current + self.remanence)


@dataclass(frozen=True)
class Aperture:
    name: str
    radius: float  # m, a thin circular collimator


Element = Drift | Quad | Aperture


def _plane(c: torch.Tensor, s: torch.Tensor, cp: torch.Tensor, sp: torch.Tensor) -> torch.Tensor:
    m = torch.zeros(*c.shape, 2, 2, dtype=torch.float64)
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, s, cp, sp
    return m


def _quad_plane(k: torch.Tensor, length: float) -> torch.Tensor:
    """``[B, 2, 2]`` map of a thick quad of strength ``k`` (m⁻², > 0 focuses) in one plane, any sign of k."""
    w = k.abs().sqrt()
    phi = w * length
    focusing = k > 0
    tiny = phi < 1e-8
    w_safe = torch.where(tiny, torch.ones_like(w), w)
    cos_, sin_ = torch.where(focusing, phi.cos(), phi.cosh()), torch.where(focusing, phi.sin(), phi.sinh())
    c = torch.where(tiny, torch.ones_like(k), cos_)
    s = torch.where(tiny, torch.full_like(k, length), sin_ / w_safe)
    cp = torch.where(tiny, -k * length, torch.where(focusing, -w * sin_, w * sin_))
    return _plane(c, s, cp, c)


def _map(x: torch.Tensor, y: torch.Tensor, offset: tuple[float, float] = (0.0, 0.0)) -> torch.Tensor:
    """``[B, 5, 5]`` affine map on (x, x', y, y', 1) from plane maps acting about the centre ``offset``."""
    m = torch.zeros(x.shape[0], 5, 5, dtype=torch.float64)
    m[:, 0:2, 0:2], m[:, 2:4, 2:4], m[:, 4, 4] = x, y, 1.0
    # about a displaced centre d: u -> M (u - d) + d, so the constant column is (1 - M) d
    for rows, d in ((slice(0, 2), offset[0]), (slice(2, 4), offset[1])):
        centre = torch.zeros(5, dtype=torch.float64)
        centre[rows.start] = d
        m[:, rows, 4] = (centre[rows] - m[:, rows, :4] @ centre[:4]).expand(x.shape[0], 2)
    return m


def checkpoint_maps(
    rigidity: float, currents: torch.Tensor, lattice: tuple[Element, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Maps from the entrance to every aperture check: ``[B, J, 5, 5]``, and the radii there ``[J]``.

    Checks are at the end of every element and at the middle of every quadrupole; quads take the
    columns of ``currents`` (A) in lattice order, and ``rigidity`` Bρ (T·m) turns gradients into
    strengths ``k = g / Bρ``.
    """
    batch = currents.shape[0]
    total = torch.eye(5, dtype=torch.float64).expand(batch, 5, 5)
    maps, radii = [], []
    quads = iter(range(currents.shape[1]))
    for element in lattice:
        if isinstance(element, Aperture):
            steps = [torch.eye(5, dtype=torch.float64).expand(batch, 5, 5)]
        elif isinstance(element, Drift):
            d = _plane(*(torch.full((batch,), v, dtype=torch.float64) for v in (1.0, element.length, 0.0, 1.0)))
            steps = [_map(d, d)]
        else:
            k = element.gradient(currents[:, next(quads)]) / rigidity
            half = _map(_quad_plane(k, element.length / 2), _quad_plane(-k, element.length / 2), element.offset)
            steps = [half, half]
        for step in steps:
            total = step @ total
            maps.append(total)
            radii.append(element.radius)
    return torch.stack(maps, dim=1), torch.tensor(radii, dtype=torch.float64)


def track(
    particles: torch.Tensor, rigidity: float, currents: torch.Tensor, lattice: tuple[Element, ...]
) -> torch.Tensor:
    """Which of the ``[N, 4]`` entrance particles reach the end of ``lattice``: ``[B, N]`` bool."""
    maps, radii = checkpoint_maps(rigidity, currents, lattice)
    homogeneous = torch.cat([particles, torch.ones(particles.shape[0], 1, dtype=torch.float64)], dim=-1).T
    alive = torch.ones(currents.shape[0], particles.shape[0], dtype=torch.bool)
    # One check at a time keeps every intermediate [B, N]: far faster than one [B, N, J] product.
    for j, radius in enumerate(radii.tolist()):
        x, y = maps[:, j, 0, :] @ homogeneous, maps[:, j, 2, :] @ homogeneous
        alive &= x.mul_(x).addcmul_(y, y) < radius * radius
    return alive
