"""AMIS simulator: optics against Cheetah, transmission physics, species that differ but correlate."""

from __future__ import annotations

import math

import cheetah
import pytest
import torch

from models.amis import AMIS_INPUTS, LATTICE, SPECIES, AmisSimulator
from models.amis.beamline import Drift, Quad, checkpoint_maps, track

BEST_14N = [83.0, 71.0, 62.0, 46.4, 50.5]  # found by Nelder-Mead from the best of 3000 random settings
BEST_16O = [79.0, 67.5, 58.1, 43.3, 44.7]


@pytest.fixture(scope="module")
def sims() -> dict[str, AmisSimulator]:
    return {name: AmisSimulator(name, n_particles=1000) for name in SPECIES}


def _uniform(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    high = torch.tensor([c.high for c in AMIS_INPUTS], dtype=torch.float64)
    return high * torch.rand(n, 5, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("k", [4.0, -2.5, 1e-12])
def test_thick_quad_matches_cheetah(k):
    quad = Quad("Q", 0.3, radius=1.0, polarity=1, tesla_per_metre_per_amp=1.0, remanence=0.0)
    rigidity = 0.5
    maps, _ = checkpoint_maps(rigidity, torch.tensor([[k * rigidity]], dtype=torch.float64), (quad,))
    ours = maps[0, -1, :4, :4]
    reference = cheetah.Quadrupole(length=torch.tensor(0.3), k1=torch.tensor(k))  # Cheetah works in float32
    theirs = reference.first_order_transfer_map(torch.tensor(1e9), cheetah.Species("proton"))
    torch.testing.assert_close(ours, theirs[:4, :4].to(torch.float64), rtol=1e-5, atol=1e-6)


def test_misaligned_quad_keeps_a_particle_on_its_centre():
    quad = Quad("Q", 0.3, radius=1.0, polarity=1, tesla_per_metre_per_amp=1.0, remanence=0.0, offset=(2e-3, -1e-3))
    maps, _ = checkpoint_maps(0.5, torch.tensor([[3.0]], dtype=torch.float64), (quad,))
    on_centre = torch.tensor([2e-3, 0.0, -1e-3, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(maps[0, -1] @ on_centre, on_centre)
    off_centre = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    kicked = maps[0, -1] @ off_centre
    assert kicked[1] > 0 and kicked[3] > 0  # pulled towards the centre in x (focusing), pushed away in y


def test_apertures_cut_where_the_particle_is():
    # x' = 10 mrad: at 1.5 m from the start a particle is 15 mm off axis
    particle = torch.tensor([[0.0, 0.01, 0.0, 0.0]], dtype=torch.float64)
    no_quads = torch.zeros(1, 0, dtype=torch.float64)
    assert track(particle, 1.0, no_quads, (Drift(1.5, 0.016),)).item()
    assert not track(particle, 1.0, no_quads, (Drift(1.5, 0.014),)).item()


def test_rigidity_follows_the_charge_to_mass_ratio():
    n, o = SPECIES["14N"], SPECIES["16O"]
    beta_gamma = math.sqrt((1 + 1.5 / 931.494) ** 2 - 1)
    assert n.rigidity == pytest.approx(14 * 931.494e6 * beta_gamma / 299_792_458 / 5, rel=1e-9)
    assert o.rigidity / n.rigidity == pytest.approx((16 / 6) / (14 / 5), rel=1e-9)


def test_outputs_shape_units_and_determinism(sims):
    sim = sims["14N"]
    x = _uniform(12, 1).reshape(3, 4, 5)
    y = sim(x)
    assert y.shape == (3, 4, 3) and y.dtype == torch.float64
    fc1, target, transmission = y.unbind(-1)
    assert ((transmission >= 0) & (transmission <= 1)).all()
    torch.testing.assert_close(target, fc1 * transmission)
    assert torch.all(fc1 == SPECIES["14N"].current)  # the whole beam passes the entrance collimator
    torch.testing.assert_close(sim(x), y, rtol=0, atol=0)  # deterministic given the currents
    torch.testing.assert_close(AmisSimulator("14N", n_particles=1000)(x), y, rtol=0, atol=0)  # seeded
    assert sim(torch.empty(0, 5, dtype=torch.float64)).shape == (0, 3)
    assert sim.evaluate({"AMIS:Q1:CURRENT": 83.0})["transmission"].shape == ()


@pytest.mark.parametrize("species", ["14N", "16O"])
def test_no_transmission_with_quads_off_or_saturated(sims, species):
    sim = sims[species]
    off, full, beyond = (torch.full((5,), v, dtype=torch.float64) for v in (0.0, 100.0, 300.0))
    assert sim(off)[2] < 0.015  # the unfocused beam overfills the 5 mm target collimator (measured 1.0 %, 0.6 %)
    assert sim(full)[2] < 0.01 and sim(beyond)[2] == 0.0  # overfocused beam hits the slit and pipe


def test_known_good_tunes_and_a_non_trivial_optimum(sims):
    n, o = sims["14N"], sims["16O"]
    best_n, best_o = (torch.tensor(b, dtype=torch.float64) for b in (BEST_14N, BEST_16O))
    assert n(best_n)[2] > 0.97 and o(best_o)[2] > 0.97
    # the tune of one species is a poor tune of the other: the optimum moves with species
    assert o(best_n)[2] < 0.5 and n(best_o)[2] < 0.95
    # interior optimum: ±20 A on any quad loses transmission (measured: 24 % to 90 % of it)
    for i in range(5):
        for step in (-20.0, 20.0):
            moved = best_n.clone()
            moved[i] += step
            assert n(moved)[2] < n(best_n)[2] - 0.15, (i, step)
    # start points near zero exist in the range (the paper's BO began near 0 %)
    t = o(_uniform(200, 2))[:, 2]
    assert (t < 0.02).float().mean() > 0.3


def test_species_differ_but_correlate(sims):
    x = _uniform(3000, 0)
    t_n, t_o = sims["14N"](x)[:, 2], sims["16O"](x)[:, 2]
    r = float(torch.corrcoef(torch.stack([t_n, t_o]))[0, 1])
    # measured: r = 0.87 here; over 8 draws of 3000 settings, 0.82 to 0.88
    assert 0.75 < r < 0.95
    assert (t_n - t_o).abs().max() > 0.3


def test_lattice_and_bad_species():
    assert [q.name for q in LATTICE if isinstance(q, Quad)] == ["Q1", "Q2", "Q3", "Q4", "Q5"]
    assert [c.name for c in AMIS_INPUTS] == [f"AMIS:Q{i}:CURRENT" for i in range(1, 6)]
    q = next(e for e in LATTICE if isinstance(e, Quad))
    g = q.gradient(torch.tensor([0.0, 10.0, 20.0], dtype=torch.float64))
    torch.testing.assert_close(g[2] - g[1], g[1] - g[0])  # linear current → gradient calibration
    with pytest.raises(ValueError, match="species '12C' unknown"):
        AmisSimulator("12C")
