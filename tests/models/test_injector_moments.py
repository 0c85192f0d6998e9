"""The injector's second-moment maps: against M Σ Mᵀ, against Cheetah's transfer maps, and SOL1's Larmor frame."""

from __future__ import annotations

import math

import cheetah
import pytest
import torch

from models.injector.moments import Moments, circle_as_square, quadrupole

MC2_EV = 0.51099895e6
ENERGY = torch.tensor(6.0e6, dtype=torch.float64)  # total, eV
BG = math.sqrt((6.0e6 / MC2_EV) ** 2 - 1)
ELECTRON = cheetah.Species("electron")


def _random_sigma(seed: int) -> torch.Tensor:
    a = torch.randn(4, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return a @ a.T + 0.1 * torch.eye(4, dtype=torch.float64)


def _apply(m: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    return m @ sigma @ m.T


def _to_p(m: torch.Tensor, bg: float) -> torch.Tensor:
    """A 4×4 map in (x, x', y, y') as the map in (x, βγx', y, βγy')."""
    d = torch.diag(torch.tensor([1.0, bg, 1.0, bg], dtype=torch.float64))
    return d @ m @ torch.linalg.inv(d)


def test_every_map_is_m_sigma_mt():
    sigma = _random_sigma(0)
    beam = Moments.from_matrix(sigma)
    torch.testing.assert_close(beam.matrix(), sigma)
    def t(v):
        return torch.tensor(v, dtype=torch.float64)
    drift = torch.eye(4, dtype=torch.float64)
    drift[0, 1] = drift[2, 3] = 0.7
    torch.testing.assert_close(beam.drift(t(0.7)).matrix(), _apply(drift, sigma))
    kick = torch.eye(4, dtype=torch.float64)
    kick[1, 0], kick[1, 2], kick[3, 0], kick[3, 2] = -0.3, -0.2, -0.2, 0.5
    torch.testing.assert_close(beam.kick(t(0.3), t(0.2), t(-0.5)).matrix(), _apply(kick, sigma))
    mx, my = (t(0.9), t(0.4), t(-0.3), t(1.2)), (t(1.1), t(-0.2), t(0.5), t(0.8))
    blocks = torch.zeros(4, 4, dtype=torch.float64)
    blocks[:2, :2] = torch.tensor([[0.9, 0.4], [-0.3, 1.2]])
    blocks[2:, 2:] = torch.tensor([[1.1, -0.2], [0.5, 0.8]])
    torch.testing.assert_close(beam.planes(mx, my).matrix(), _apply(blocks, sigma))
    c, s = math.cos(0.4), math.sin(0.4)
    rot = torch.tensor([[c, 0, s, 0], [0, c, 0, s], [-s, 0, c, 0], [0, -s, 0, c]], dtype=torch.float64)
    torch.testing.assert_close(beam.rotate(t(0.4)).matrix(), _apply(rot, sigma))


def test_quadrupole_matches_cheetah_on_both_signs():
    for k1 in (-19.0, -1e-8, 0.0, 7.0, 19.0):
        expected = cheetah.Quadrupole(
            length=torch.tensor(0.108, dtype=torch.float64), k1=torch.tensor(k1, dtype=torch.float64),
            dtype=torch.float64,
        ).first_order_transfer_map(ENERGY, ELECTRON)[:4, :4]
        mx, my = quadrupole(torch.tensor(k1, dtype=torch.float64), 0.108, torch.tensor(BG, dtype=torch.float64))
        got = torch.zeros(4, 4, dtype=torch.float64)
        got[:2, :2] = torch.stack([torch.stack(mx[:2]), torch.stack(mx[2:])])
        got[2:, 2:] = torch.stack([torch.stack(my[:2]), torch.stack(my[2:])])
        torch.testing.assert_close(got, _to_p(expected, BG), rtol=1e-9, atol=1e-12)


def _larmor_solenoid(beam: Moments, k: float, length: float, steps: int, tilted_kick=None) -> Moments:
    """A hard-edge solenoid (k = B/2Bρ) in its Larmor frame: focusing βγk² in both planes, leapfrog
    steps, an optional thin quad (g, tilt) at the middle seen turned by the Larmor angle there,
    and the turn back to the lab at the end."""
    ds = length / steps
    focus = BG * k * k
    zero = torch.zeros((), dtype=torch.float64)
    for i in range(steps):
        beam = beam.kick(focus * ds / 2 + zero, zero, focus * ds / 2 + zero)
        beam = beam.drift(zero + ds / BG)
        beam = beam.kick(focus * ds / 2 + zero, zero, focus * ds / 2 + zero)
        if tilted_kick is not None and i + 1 == steps // 2:
            g, tilt = tilted_kick
            angle = 2 * (tilt + k * length / 2)
            beam = beam.kick(zero + g * math.cos(angle), zero + g * math.sin(angle), zero - g * math.cos(angle))
    return beam.rotate(torch.tensor(k * length, dtype=torch.float64))


def test_larmor_frame_solenoid_matches_cheetah():
    sigma = _random_sigma(1) * 1e-6
    k, length = 4.2, 0.275
    expected = cheetah.Solenoid(
        length=torch.tensor(length, dtype=torch.float64), k=torch.tensor(k, dtype=torch.float64), dtype=torch.float64
    ).first_order_transfer_map(ENERGY, ELECTRON)[:4, :4]
    got = _larmor_solenoid(Moments.from_matrix(sigma), k, length, steps=400).matrix()
    torch.testing.assert_close(got, _apply(_to_p(expected, BG), sigma), rtol=2e-5, atol=1e-12)


@pytest.mark.parametrize("tilt", [0.0, math.pi / 4, 0.3])
def test_a_quad_inside_the_solenoid_is_seen_turned_by_the_larmor_angle(tilt):
    # Cheetah: half solenoid, thin tilted quad, half solenoid (the inner fringes cancel at equal energy)
    k, length, k1l = 4.2, 0.275, 0.8
    def t(v):
        return torch.tensor(v, dtype=torch.float64)
    half = cheetah.Solenoid(length=t(length / 2), k=t(k), dtype=torch.float64)
    quad = cheetah.Quadrupole(length=t(1e-6), k1=t(k1l / 1e-6), tilt=t(tilt), dtype=torch.float64)
    maps = [e.first_order_transfer_map(ENERGY, ELECTRON)[:4, :4] for e in (half, quad, half)]
    expected = _to_p(maps[2] @ maps[1] @ maps[0], BG)
    sigma = _random_sigma(2) * 1e-6
    got = _larmor_solenoid(Moments.from_matrix(sigma), k, length, steps=400, tilted_kick=(BG * k1l, tilt)).matrix()
    torch.testing.assert_close(got, _apply(expected, sigma), rtol=1e-4, atol=1e-12)


def test_clip_keeps_a_small_beam_and_cuts_a_large_one_to_a_uniform_core():
    small = Moments.from_matrix(_random_sigma(3) * 1e-8)
    kept, transmitted = small.clip(0.01)
    torch.testing.assert_close(kept.matrix(), small.matrix(), rtol=1e-9, atol=0)
    assert transmitted.item() == pytest.approx(1.0, abs=1e-12)
    wide = Moments.round(torch.tensor(1.0, dtype=torch.float64), torch.tensor(1e-6, dtype=torch.float64))
    cut, transmitted = wide.clip(0.01)
    # far inside the Gaussian's width, what passes is uniform over the square: ⟨x²⟩ = a²/3
    assert cut.xx.item() == pytest.approx(1e-4 / 3, rel=1e-3)
    assert transmitted.item() == pytest.approx((0.02 / math.sqrt(2 * math.pi)) ** 2, rel=1e-3)
    assert circle_as_square(1.0) ** 2 * 4 == pytest.approx(math.pi)
