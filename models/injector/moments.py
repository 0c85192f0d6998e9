"""Second moments of the transverse phase space, moved by linear maps written out element by element.

Coordinates are (x, Px, y, Py) with P = βγ x' the normalized transverse momentum, so acceleration
needs no damping term and √det of a plane's block is its normalized emittance. A beam is ten
``[batch, slices]`` tensors, one per distinct element of the symmetric 4×4 matrix; every map below
updates them in closed form. That is ~20× cheaper than ``M Σ Mᵀ`` on 4×4 tensors, and it is what
lets a batch of settings be tracked with many space-charge steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

SQRT_PI_HALF = math.sqrt(math.pi) / 2
INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)


@dataclass
class Moments:
    """⟨uv⟩ for u, v in (x, a, y, b): a = Px, b = Py; ``xb`` is ⟨x Py⟩, ``ay`` is ⟨Px y⟩."""

    xx: torch.Tensor
    xa: torch.Tensor
    aa: torch.Tensor
    yy: torch.Tensor
    yb: torch.Tensor
    bb: torch.Tensor
    xy: torch.Tensor
    xb: torch.Tensor
    ay: torch.Tensor
    ab: torch.Tensor

    @classmethod
    def round(cls, size2: torch.Tensor, momentum2: torch.Tensor) -> Moments:
        """An uncorrelated round beam: ⟨x²⟩ = ⟨y²⟩ = size2, ⟨Px²⟩ = ⟨Py²⟩ = momentum2."""
        zero = torch.zeros_like(size2)
        return cls(size2, zero, momentum2, size2, zero, momentum2, zero, zero, zero, zero)

    def matrix(self) -> torch.Tensor:
        """The ``[..., 4, 4]`` matrix (for tests and diagnostics)."""
        rows = [
            [self.xx, self.xa, self.xy, self.xb],
            [self.xa, self.aa, self.ay, self.ab],
            [self.xy, self.ay, self.yy, self.yb],
            [self.xb, self.ab, self.yb, self.bb],
        ]
        return torch.stack([torch.stack(r, -1) for r in rows], -2)

    @classmethod
    def from_matrix(cls, m: torch.Tensor) -> Moments:
        return cls(m[..., 0, 0], m[..., 0, 1], m[..., 1, 1], m[..., 2, 2], m[..., 2, 3], m[..., 3, 3],
                   m[..., 0, 2], m[..., 0, 3], m[..., 1, 2], m[..., 1, 3])

    def weighted_sum(self, w: torch.Tensor) -> Moments:
        """Σ_i w_i Σ_i over the last (slice) dimension: the projected moments of centred slices."""
        return Moments(**{f.name: (w * getattr(self, f.name)).sum(-1) for f in fields(self)})

    def emittances(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized emittances √det of the (x, Px) and (y, Py) blocks."""
        ex = torch.clamp(self.xx * self.aa - self.xa**2, min=0.0)
        ey = torch.clamp(self.yy * self.bb - self.yb**2, min=0.0)
        return torch.sqrt(ex), torch.sqrt(ey)

    # --- maps -----------------------------------------------------------------------------------

    def drift(self, length: torch.Tensor) -> Moments:
        """x += L·Px, y += L·Py, with L = ∫ dz / (βγ) over the step (its geometric length at βγ = 1)."""
        L = length
        return Moments(
            xx=self.xx + 2 * L * self.xa + L * L * self.aa,
            xa=self.xa + L * self.aa,
            aa=self.aa,
            yy=self.yy + 2 * L * self.yb + L * L * self.bb,
            yb=self.yb + L * self.bb,
            bb=self.bb,
            xy=self.xy + L * (self.xb + self.ay) + L * L * self.ab,
            xb=self.xb + L * self.ab,
            ay=self.ay + L * self.ab,
            ab=self.ab,
        )

    def kick(self, kxx: torch.Tensor, kxy: torch.Tensor, kyy: torch.Tensor) -> Moments:
        """A thin lens: Px −= kxx·x + kxy·y, Py −= kxy·x + kyy·y (kxy ≠ 0 couples the planes)."""
        xx, xy, yy = self.xx, self.xy, self.yy
        return Moments(
            xx=xx,
            xa=self.xa - kxx * xx - kxy * xy,
            aa=self.aa - 2 * (kxx * self.xa + kxy * self.ay) + kxx * kxx * xx + 2 * kxx * kxy * xy + kxy * kxy * yy,
            yy=yy,
            yb=self.yb - kxy * xy - kyy * yy,
            bb=self.bb - 2 * (kxy * self.xb + kyy * self.yb) + kxy * kxy * xx + 2 * kxy * kyy * xy + kyy * kyy * yy,
            xy=xy,
            xb=self.xb - kxy * xx - kyy * xy,
            ay=self.ay - kxx * xy - kxy * yy,
            ab=(self.ab - kxy * self.xa - kyy * self.ay - kxx * self.xb - kxy * self.yb
                + kxx * kxy * xx + (kxx * kyy + kxy * kxy) * xy + kxy * kyy * yy),
        )

    def planes(self, mx: tuple[torch.Tensor, ...], my: tuple[torch.Tensor, ...]) -> Moments:
        """Uncoupled maps (m11, m12, m21, m22) of the (x, Px) and (y, Py) planes: Σ → M Σ Mᵀ blockwise."""
        a11, a12, a21, a22 = mx
        b11, b12, b21, b22 = my
        xx, xa, aa = self.xx, self.xa, self.aa
        yy, yb, bb = self.yy, self.yb, self.bb
        # cross block C = [[xy, xb], [ay, ab]] → A C Bᵀ
        c11 = a11 * self.xy + a12 * self.ay
        c12 = a11 * self.xb + a12 * self.ab
        c21 = a21 * self.xy + a22 * self.ay
        c22 = a21 * self.xb + a22 * self.ab
        return Moments(
            xx=a11 * a11 * xx + 2 * a11 * a12 * xa + a12 * a12 * aa,
            xa=a11 * a21 * xx + (a11 * a22 + a12 * a21) * xa + a12 * a22 * aa,
            aa=a21 * a21 * xx + 2 * a21 * a22 * xa + a22 * a22 * aa,
            yy=b11 * b11 * yy + 2 * b11 * b12 * yb + b12 * b12 * bb,
            yb=b11 * b21 * yy + (b11 * b22 + b12 * b21) * yb + b12 * b22 * bb,
            bb=b21 * b21 * yy + 2 * b21 * b22 * yb + b22 * b22 * bb,
            xy=c11 * b11 + c12 * b12,
            xb=c11 * b21 + c12 * b22,
            ay=c21 * b11 + c22 * b12,
            ab=c21 * b21 + c22 * b22,
        )

    def rotate(self, angle: torch.Tensor) -> Moments:
        """Coordinates in axes turned by ``angle``: x → c x + s y, y → −s x + c y (and P alike)."""
        c, s = torch.cos(angle), torch.sin(angle)
        cc, ss, cs = c * c, s * s, c * s

        # ⟨u u⟩, ⟨u v⟩, ⟨v v⟩ for u the x-like and v the y-like coordinate
        def pair(uu: torch.Tensor, uv: torch.Tensor,
                 vv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            return (cc * uu + 2 * cs * uv + ss * vv, cs * (vv - uu) + (cc - ss) * uv, ss * uu - 2 * cs * uv + cc * vv)

        xx, xy, yy = pair(self.xx, self.xy, self.yy)
        aa, ab, bb = pair(self.aa, self.ab, self.bb)
        # mixed position-momentum terms: ⟨x Px⟩, ⟨x Py⟩, ⟨y Px⟩, ⟨y Py⟩
        xa = cc * self.xa + cs * (self.xb + self.ay) + ss * self.yb
        yb = ss * self.xa - cs * (self.xb + self.ay) + cc * self.yb
        xb = cc * self.xb - cs * self.xa + cs * self.yb - ss * self.ay
        ay = cc * self.ay - cs * self.xa + cs * self.yb - ss * self.xb
        return Moments(xx, xa, aa, yy, yb, bb, xy, xb, ay, ab)

    def clip(self, half_width: float) -> tuple[Moments, torch.Tensor]:
        """Particles beyond ±half_width in x, then in y, are lost (a square aperture); returns the
        moments of what passes, taken as Gaussian again, and the transmitted fraction per slice."""
        out, tx = _truncate(self, half_width, "x")
        out, ty = _truncate(out, half_width, "y")
        return out, tx * ty


def circle_as_square(radius: float) -> float:
    """The half-width of the square with the area of a circular bore of ``radius``."""
    return radius * SQRT_PI_HALF


def _truncate(m: Moments, a: float, plane: str) -> tuple[Moments, torch.Tensor]:
    """A Gaussian cut at |u| ≤ a: Var(u) → v·Var(u) and every covariance with u scaled so that the
    conditional moments of the other coordinates given u stay those of the Gaussian."""
    var = m.xx if plane == "x" else m.yy
    sigma = torch.sqrt(var)
    r = a / sigma
    transmitted = torch.erf(r / math.sqrt(2.0))
    ratio = torch.clamp(1 - 2 * r * INV_SQRT2PI * torch.exp(-0.5 * r * r) / transmitted, min=1e-12)
    # Σ → Σ − (1 − v) c cᵀ / Var(u), with c the column of covariances with u
    shrink = (1 - ratio) / var
    if plane == "x":
        c = {"x": m.xx, "a": m.xa, "y": m.xy, "b": m.xb}
    else:
        c = {"x": m.xy, "a": m.ay, "y": m.yy, "b": m.yb}
    updated = {f.name: getattr(m, f.name) - shrink * c[f.name[0]] * c[f.name[1]] for f in fields(m)}
    return Moments(**updated), transmitted


def _cos_sin(k: torch.Tensor, length: float, terms: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    """cos(√k L) and sin(√k L)/√k as power series in k L²: smooth through k = 0 and for k < 0.

    |k| L² stays below ~0.3 for the injector's quads, where twelve terms are exact to machine precision.
    """
    u = -k * length**2
    c, s = torch.ones_like(k), torch.ones_like(k)
    term_c, term_s = torch.ones_like(k), torch.ones_like(k)
    for n in range(1, terms):
        term_c = term_c * u / ((2 * n - 1) * (2 * n))
        term_s = term_s * u / ((2 * n) * (2 * n + 1))
        c, s = c + term_c, s + term_s
    return c, s * length


def quadrupole(k1: torch.Tensor, length: float, beta_gamma: torch.Tensor) -> tuple[tuple[torch.Tensor, ...], ...]:
    """Thick quadrupole maps of the (x, Px) and (y, Py) planes; k1 > 0 focuses in x (1/m², x'' = −k1 x)."""
    cx, sx = _cos_sin(k1, length)
    cy, sy = _cos_sin(-k1, length)
    return (cx, sx / beta_gamma, -k1 * sx * beta_gamma, cx), (cy, sy / beta_gamma, k1 * sy * beta_gamma, cy)
