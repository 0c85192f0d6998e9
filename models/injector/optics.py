"""Linear transfer maps of the 4D transverse phase space (x, x', y, y'), batched and differentiable.

Every map is a ``[..., 4, 4]`` tensor built from ``[...]`` strengths, so one call transports a whole
batch of machine settings (and the bunch slices inside each) at once. Beam moments are carried as
sigma matrices ``Σ = <u uᵀ>`` and move as ``M Σ Mᵀ``.
"""

from __future__ import annotations

import math

import torch

SQRT8 = math.sqrt(8.0)


def transport(sigma: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    return m @ sigma @ m.transpose(-1, -2)


def _blocks(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """An uncoupled 4×4 map from its ``[..., 2, 2]`` x and y blocks."""
    x, y = torch.broadcast_tensors(x, y)
    zero = torch.zeros_like(x)
    return torch.cat([torch.cat([x, zero], -1), torch.cat([zero, y], -1)], -2)


def _mat2(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    a, b, c, d = torch.broadcast_tensors(a, b, c, d)
    return torch.stack([torch.stack([a, b], -1), torch.stack([c, d], -1)], -2)


def drift(length: float, like: torch.Tensor) -> torch.Tensor:
    one, zero = torch.ones_like(like), torch.zeros_like(like)
    block = _mat2(one, one * length, zero, one)
    return _blocks(block, block)


def thin_kick(like: torch.Tensor, kxx: torch.Tensor, kxy: torch.Tensor, kyy: torch.Tensor) -> torch.Tensor:
    """``x' -= kxx·x + kxy·y``, ``y' -= kxy·x + kyy·y``: a thin lens, possibly coupling the planes."""
    kxx, kxy, kyy = torch.broadcast_tensors(kxx, kxy, kyy)
    m = torch.eye(4, dtype=like.dtype).expand(*kxx.shape, 4, 4).clone()
    m[..., 1, 0] = -kxx
    m[..., 1, 2] = -kxy
    m[..., 3, 0] = -kxy
    m[..., 3, 2] = -kyy
    return m


def _cs(k: torch.Tensor, length: float, terms: int = 10) -> tuple[torch.Tensor, torch.Tensor]:
    """cos(√k L) and sin(√k L)/√k as power series in k L², smooth through k = 0 and for k < 0.

    |k| L² stays below ~0.3 for the injector's quads, where ten terms are exact to machine precision.
    """
    u = -k * length**2
    c = torch.ones_like(k)
    s = torch.ones_like(k)
    term_c, term_s = torch.ones_like(k), torch.ones_like(k)
    for n in range(1, terms):
        term_c = term_c * u / ((2 * n - 1) * (2 * n))
        term_s = term_s * u / ((2 * n) * (2 * n + 1))
        c = c + term_c
        s = s + term_s
    return c, s * length


def quadrupole(k1: torch.Tensor, length: float) -> torch.Tensor:
    """Thick normal quadrupole; k1 > 0 focuses in x (1/m²)."""
    cx, sx = _cs(k1, length)
    cy, sy = _cs(-k1, length)
    return _blocks(_mat2(cx, sx, -k1 * sx, cx), _mat2(cy, sy, k1 * sy, cy))


def solenoid(k: torch.Tensor, length: float) -> torch.Tensor:
    """Thick hard-edge solenoid with ``k = B / (2 Bρ)`` (1/m), fringe fields included (rotating frame not undone)."""
    theta = k * length
    c, s = torch.cos(theta), torch.sin(theta)
    s_over_k = length * torch.sinc(theta / math.pi)
    rows = [
        [c * c, c * s_over_k, s * c, s * s_over_k],
        [-k * s * c, c * c, -k * s * s, s * c],
        [-s * c, -s * s_over_k, c * c, c * s_over_k],
        [k * s * s, -s * c, -k * s * c, c * c],
    ]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def cavity_edge(gamma_prime: torch.Tensor, gamma: torch.Tensor, entrance: bool) -> torch.Tensor:
    """Edge focusing of a standing-wave cavity (Rosenzweig–Serafini): a thin lens of strength γ'/(2γ).

    It focuses at the entrance and defocuses at the exit; ``gamma_prime`` is dγ/ds in 1/m.
    """
    k = gamma_prime / (2 * gamma) * (1.0 if entrance else -1.0)
    return thin_kick(gamma, k, torch.zeros_like(k), k)


def cavity_body(
    gamma_in: torch.Tensor, gamma_out: torch.Tensor, gamma_prime: torch.Tensor, cos_phi: torch.Tensor
) -> torch.Tensor:
    """Inside a π-mode standing-wave cavity: ponderomotive focusing and adiabatic damping (R–S, η = 1).

    The exact solution of x'' + (γ'/γ) x' + γ'² x / (8 γ² cos²φ) = 0, so it composes over sub-steps.
    """
    alpha = torch.log(gamma_out / gamma_in) / (SQRT8 * cos_phi)
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    block = _mat2(
        ca,
        SQRT8 * cos_phi * gamma_in / gamma_prime * sa,
        -gamma_prime / (SQRT8 * cos_phi * gamma_out) * sa,
        gamma_in / gamma_out * ca,
    )
    return _blocks(block, block)


def space_charge_kick(sigma: torch.Tensor, perveance: torch.Tensor, ds: float) -> torch.Tensor:
    """Linear space-charge kick of a long elliptical slice over ``ds``, for any tilt of the ellipse.

    For rms semi-axes a, b in the beam's own axes the defocusing is K/(2a(a+b)) and K/(2b(a+b)).
    With P the x-y covariance block and s = √det P this is (K/2)(P + s·I)⁻¹ in the lab frame,
    a closed form that needs no eigen-decomposition.
    """
    pxx, pxy, pyy = sigma[..., 0, 0], sigma[..., 0, 2], sigma[..., 2, 2]
    s = torch.sqrt(torch.clamp(pxx * pyy - pxy * pxy, min=1e-30))
    axx, ayy = pxx + s, pyy + s
    det = axx * ayy - pxy * pxy
    scale = -0.5 * perveance * ds / det  # negative strength: defocusing
    return thin_kick(sigma[..., 0, 0], scale * ayy, -scale * pxy, scale * axx)
