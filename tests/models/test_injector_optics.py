"""The transfer maps of the injector simulator, checked against closed forms and against Cheetah."""

from __future__ import annotations

import math

import cheetah
import torch

from models.injector import optics

MC2_EV = 0.51099895e6


def test_cavity_matches_cheetah_standing_wave():
    # L0A at the gun's 6 MeV, on and off crest: edge kicks + body = Rosenzweig–Serafini as in Cheetah
    for phase_deg in (-25.0, -9.5, 0.0, 10.0):
        energy = torch.tensor(6e6 + MC2_EV, dtype=torch.float64)
        cavity = cheetah.Cavity(
            length=torch.tensor(3.0, dtype=torch.float64),
            voltage=torch.tensor(58e6, dtype=torch.float64),
            phase=torch.tensor(phase_deg, dtype=torch.float64),
            frequency=torch.tensor(2.856e9, dtype=torch.float64),
            dtype=torch.float64,
        )
        expected = cavity.first_order_transfer_map(energy, cheetah.Species("electron"))[:4, :4]
        cos_phi = torch.tensor(math.cos(math.radians(phase_deg)), dtype=torch.float64)
        gamma_in = energy / MC2_EV
        gain = 58e6 / MC2_EV * cos_phi
        gamma_out = gamma_in + gain
        m = (
            optics.cavity_edge(gain / 3.0, gamma_out, entrance=False)
            @ optics.cavity_body(gamma_in, gamma_out, gain / 3.0, cos_phi)
            @ optics.cavity_edge(gain / 3.0, gamma_in, entrance=True)
        )
        # Cheetah keeps β < 1 in its energy terms, this model takes β = 1 after the gun
        torch.testing.assert_close(m, expected, rtol=2e-3, atol=2e-4)


def test_cavity_body_composes_over_sub_steps():
    cos_phi = torch.tensor(0.9, dtype=torch.float64)
    g0, g1, g2 = (torch.tensor(v, dtype=torch.float64) for v in (12.7, 40.0, 124.0))
    gp = (g2 - g0) / 3.0
    whole = optics.cavity_body(g0, g2, gp, cos_phi)
    split = optics.cavity_body(g1, g2, gp, cos_phi) @ optics.cavity_body(g0, g1, gp, cos_phi)
    torch.testing.assert_close(split, whole)
    # determinant γi/γf: the normalized emittance is conserved, the geometric one damps
    torch.testing.assert_close(torch.linalg.det(whole), (g0 / g2) ** 2)


def test_solenoid_matches_cheetah():
    k = torch.tensor([-3.0, 0.0, 1e-9, 4.2], dtype=torch.float64)
    for ki in k:
        expected = cheetah.Solenoid(
            length=torch.tensor(0.275, dtype=torch.float64), k=ki, dtype=torch.float64
        ).first_order_transfer_map(torch.tensor(6.5e6, dtype=torch.float64), cheetah.Species("electron"))[:4, :4]
        torch.testing.assert_close(optics.solenoid(ki, 0.275), expected)


def test_quadrupole_series_matches_closed_form_on_both_sides_of_zero():
    length = 0.108
    for k1 in (-19.0, -1e-8, 0.0, 1e-8, 19.0):
        m = optics.quadrupole(torch.tensor(k1, dtype=torch.float64), length)
        r = math.sqrt(abs(k1)) if k1 else 0.0
        if k1 > 0:
            cx, sx = math.cos(r * length), math.sin(r * length) / r
        elif k1 < 0:
            cx, sx = math.cosh(r * length), math.sinh(r * length) / r
        else:
            cx, sx = 1.0, length
        assert math.isclose(m[0, 0].item(), cx, rel_tol=1e-12)
        assert math.isclose(m[0, 1].item(), sx, rel_tol=1e-12)
        assert math.isclose(m[1, 0].item(), -k1 * sx, rel_tol=1e-12, abs_tol=1e-15)
        torch.testing.assert_close(torch.linalg.det(m), torch.tensor(1.0, dtype=torch.float64))


def test_space_charge_kick_is_rotation_covariant():
    # A tilted elliptical beam gets the kick of the upright one, rotated: (K/2)(P + √det P)⁻¹
    upright = torch.diag(torch.tensor([4e-6, 1e-6, 1e-6, 1e-6], dtype=torch.float64))
    angle = 0.6
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, 0, -s, 0], [0, c, 0, -s], [s, 0, c, 0], [0, s, 0, c]], dtype=torch.float64)
    tilted = rot @ upright @ rot.T
    k = torch.tensor(1e-5, dtype=torch.float64)
    kick_upright = optics.space_charge_kick(upright, k, 1.0)
    a, b = 2e-3, 1e-3
    assert math.isclose(kick_upright[1, 0].item(), 1e-5 / (2 * a * (a + b)), rel_tol=1e-12)
    assert math.isclose(kick_upright[3, 2].item(), 1e-5 / (2 * b * (a + b)), rel_tol=1e-12)
    torch.testing.assert_close(optics.space_charge_kick(tilted, k, 1.0), rot @ kick_upright @ rot.T)
