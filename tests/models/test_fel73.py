"""fel73: 73 quads → FEL pulse energy. Optics against Cheetah, the Ming Xie formula by hand, the design
lases and is matched, detuning hurts, random settings lase at the measured rate, batching, gradients."""

from __future__ import annotations

import math

import cheetah
import pytest
import torch
from scipy.special import jv

from models.fel73 import FEL73_INPUTS, PULSE_ENERGY, Fel73Simulator
from models.fel73.design import Targets, starting_settings
from models.fel73.fel import Undulator, ming_xie, power_at
from models.fel73.lattice import build_lattice, entrance_beam
from models.fel73.transport import Transport, cheetah_covariance, quad_plane_map, twiss


@pytest.fixture(scope="module")
def sim() -> Fel73Simulator:
    torch.set_num_threads(1)
    return Fel73Simulator()


def _uniform(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    low = torch.tensor([c.low for c in FEL73_INPUTS], dtype=torch.float64)
    high = torch.tensor([c.high for c in FEL73_INPUTS], dtype=torch.float64)
    return low + (high - low) * torch.rand(n, len(FEL73_INPUTS), generator=g, dtype=torch.float64)


def test_channels_are_73_distinct_quads_whose_ranges_keep_polarity():
    assert len(FEL73_INPUTS) == 73
    assert len({c.name for c in FEL73_INPUTS}) == 73
    for c in FEL73_INPUTS:
        assert c.name.startswith("QUAD:") and c.name.endswith(":BCTRL") and c.unit == "kG"
        assert c.low < c.default < c.high
        assert c.low * c.high > 0 and c.low * c.default > 0, c.name


@pytest.mark.parametrize("k", [4.0, -2.5, 1e-12, 0.0])
def test_thick_quad_matches_cheetah(k):
    ours = quad_plane_map(torch.tensor(k, dtype=torch.float64), 0.3)
    theirs = cheetah.Quadrupole(length=torch.tensor(0.3, dtype=torch.float64), k1=torch.tensor(k, dtype=torch.float64),
                                dtype=torch.float64).first_order_transfer_map(
        torch.tensor(1e9, dtype=torch.float64), cheetah.Species("electron"))
    torch.testing.assert_close(ours, theirs[0:2, 0:2], rtol=1e-12, atol=1e-12)
    k_t = torch.tensor(k, dtype=torch.float64, requires_grad=True)
    quad_plane_map(k_t, 0.3).sum().backward()
    assert torch.isfinite(k_t.grad)


def test_transport_matches_cheetah_segment_track():
    elements, sections, quads = build_lattice()
    beam = entrance_beam()
    transport = Transport(elements, sections, quads, beam)
    transport.energy_spread.zero_()  # Cheetah's linear maps have no chromatic kicks
    x = _uniform(6, seed=3)
    ours, _ = transport(x)
    theirs = cheetah_covariance(elements, quads, transport, beam, x)
    scale = theirs[..., 0, 0].abs()[..., None, None]
    torch.testing.assert_close(ours / scale, theirs / scale, rtol=0, atol=1e-9)


def test_ming_xie_against_a_hand_computed_example():
    # LCLS-like: 13.64 GeV, 3 kA, εn = 0.4 µm, β = 30 m, σ_E/E = 1e-4, λu = 3 cm, K = 3.5 (planar, peak)
    gamma = 13.64e9 / 0.51099895e6
    emittance = 0.4e-6 / gamma
    beta, current, spread, period, k = 30.0, 3000.0, 1e-4, 0.03, 3.5
    sigma = math.sqrt(emittance * beta)
    jj = jv(0, k**2 / (4 + 2 * k**2)) - jv(1, k**2 / (4 + 2 * k**2))
    # ρ in the form of Xie's paper: (1/2γ) [ (I/I_A) (λu K [JJ] / 2π)² / (2σ²) ]^(1/3)
    rho = ((current / 17045.0) * (period * k * jj / (2 * math.pi)) ** 2 / (2 * sigma**2)) ** (1 / 3) / (2 * gamma)
    wavelength = period * (1 + k**2 / 2) / (2 * gamma**2)
    l1d = period / (4 * math.pi * math.sqrt(3) * rho)
    eta_d = l1d / (4 * math.pi * sigma**2 / wavelength)  # L_1D over the Rayleigh length
    eta_e = l1d / beta * 4 * math.pi * emittance / wavelength
    eta_g = 4 * math.pi * l1d * spread / period
    lam = (0.45 * eta_d**0.57 + 0.55 * eta_e**1.6 + 3 * eta_g**2 + 0.35 * eta_e**2.9 * eta_g**2.4
           + 51 * eta_d**0.95 * eta_g**3 + 5.4 * eta_d**0.7 * eta_e**1.9 + 1140 * eta_d**2.2 * eta_e**2.9 * eta_g**3.2)
    gain_length = l1d * (1 + lam)
    p_sat = 1.6 * rho * (l1d / gain_length) ** 2 * 13.64e9 * current
    p_noise = rho**2 * 13.64e9 * 1.602176634e-19 * 299792458.0 / wavelength
    l_sat = gain_length * math.log(9 * p_sat / p_noise)

    def t(v: float) -> torch.Tensor:
        return torch.tensor(v, dtype=torch.float64)

    out = ming_xie(Undulator(period, k, 112.2), 13.64e9, t(current), t(sigma), t(emittance), t(beta), spread)
    for name, expected in (("rho", rho), ("l1d", l1d), ("gain_length", gain_length), ("saturation_power", p_sat),
                           ("saturation_length", l_sat), ("wavelength", wavelength)):
        assert float(out[name]) == pytest.approx(expected, rel=1e-12), name
    # and the numbers are the LCLS hard X-ray regime: 1.5 Å, ρ ~ 5e-4, L_g ~ 3 m, tens of GW
    assert wavelength == pytest.approx(1.50e-10, rel=0.01)
    assert 4e-4 < rho < 7e-4 and 2.5 < gain_length < 4.0 and 1e10 < p_sat < 5e10 and 50 < l_sat < 80


def test_logistic_power_grows_from_noise_and_saturates():
    lg, p_sat, p_n = (torch.tensor(v, dtype=torch.float64) for v in (3.0, 2e10, 1e3))
    assert float(power_at(0.0, lg, p_sat, p_n)) == pytest.approx(1e3 / 9, rel=1e-9)
    assert float(power_at(30.0, lg, p_sat, p_n) / power_at(27.0, lg, p_sat, p_n)) == pytest.approx(math.e, rel=1e-3)
    assert float(power_at(500.0, lg, p_sat, p_n)) == pytest.approx(2e10, rel=1e-9)
    # a beam too poor to amplify (P_sat below the noise) stays at the noise level, finite
    weak = power_at(112.0, torch.tensor(1e12, dtype=torch.float64), torch.tensor(1e-3, dtype=torch.float64), p_n)
    assert 0 < float(weak) <= 1e3 / 9


def test_shapes_batching_and_float64(sim):
    x = _uniform(6, seed=1)
    y = sim(x)
    assert y.shape == (6, 9) and y.dtype == torch.float64
    assert sim(x.reshape(2, 3, 73)).shape == (2, 3, 9)
    assert sim(x[0]).shape == (9,)
    assert sim(x.float()).dtype == torch.float64  # float32 in, float64 out
    rows = torch.stack([sim(row) for row in x])
    torch.testing.assert_close(rows, y, rtol=1e-9, atol=0)  # batched matmuls round by batch size
    assert sim.evaluate({})[PULSE_ENERGY].item() == pytest.approx(sim.outputs[0].default, rel=1e-12)


def test_shipped_design_is_matched_and_lases(sim):
    along = sim.transport.along(sim.defaults()[None])[0]
    _, _, quads = build_lattice()
    targets = Targets(quads, sim.transport, starting_settings(quads, sim.transport))
    assert float(targets.mismatch(along).max()) < 1 + 1e-4  # L2 entry, LI27:201, undulator
    design = dict(zip(sim.output_names, sim(sim.defaults()).tolist()))
    assert 1.5 < design[PULSE_ENERGY] < 3.5  # mJ, LCLS-like
    assert design["saturation_length"] < sim.undulator.length and design["transmission"] > 0.999
    assert 15 < design["sigma_x_und"] < 35 and 15 < design["sigma_y_und"] < 35  # µm


@pytest.mark.parametrize("quad", ["QUAD:IN20:651:BCTRL", "QUAD:LI21:357:BCTRL", "QUAD:LI23:401:BCTRL",
                                  "QUAD:LI26:601:BCTRL", "QUAD:LTUH:660:BCTRL"])
def test_detuning_a_quad_lowers_the_pulse_energy(sim, quad):
    j = sim.input_names.index(quad)
    energies = []
    for factor in (1.0, 1.2, 2.0):
        x = sim.defaults()
        x[j] *= factor
        energies.append(float(sim(x)[0]))
    assert energies[0] > energies[1] > energies[2]
    assert energies[2] < 0.5 * energies[0]


def test_a_huge_beam_upstream_spoils_the_beam_for_good(sim):
    # Doubling the last matching quad before L2 blows the beam up in L2 (σδ ≈ 1 %): the chromatic
    # kicks there grow the emittance, which no rematching downstream undoes; the FEL is gone.
    x = sim.defaults()
    x[sim.input_names.index("QUAD:LI21:335:BCTRL")] *= 2.0
    along = sim.transport.along(x[None])[0]
    _, beta, _, _ = twiss(along)
    assert float(beta.max()) > 1000  # m
    grown = twiss(sim.transport(x[None])[0])[0] / twiss(sim.transport(sim.defaults()[None])[0])[0]
    assert float(grown.max()) > 3
    assert float(sim(x)[0]) < 1e-4 * sim.outputs[0].default


def test_apertures_scrape_an_unstable_lattice(sim):
    x = sim.defaults()
    l2 = [i for i, q in enumerate(build_lattice()[2]) if q.section == "L2"]
    x[l2] *= 3.0  # 3 × the FODO strength: μ > 180°, β grows cell by cell
    y = dict(zip(sim.output_names, sim(x).tolist()))
    assert y["transmission"] < 0.5 and y[PULSE_ENERGY] < 1e-6


def test_gradients_are_finite_and_lead_uphill(sim):
    x = _uniform(8, seed=2).requires_grad_(True)
    energy = sim(x)[:, 0]
    energy.log().sum().backward()
    assert torch.isfinite(x.grad).all() and (x.grad.abs().amax(dim=1) > 0).all()
    low = torch.tensor([c.low for c in FEL73_INPUTS], dtype=torch.float64)
    high = torch.tensor([c.high for c in FEL73_INPUTS], dtype=torch.float64)
    with torch.no_grad():  # a small step along the gradient (in range units) raises every one of them
        step = x.grad * (high - low) ** 2
        stepped = x + 1e-3 * step / step.norm(dim=1, keepdim=True) * (high - low).norm()
        assert (sim(stepped)[:, 0] > energy).all()


def test_fraction_of_random_settings_that_lase(sim):
    # 10 000 settings (seed 0, models/fel73/sanity.py) gave 10.3 % above 0.1 mJ; seeds 1-3 of 2000
    # gave 9.6, 10.0, 10.3 %. The binomial sd of 2000 draws is 0.7 %: ± 3 sd around 10.3 %.
    with torch.no_grad():
        energy = sim(_uniform(2000, seed=1))[:, 0]
    assert 0.082 < float((energy > 0.1).double().mean()) < 0.124
