"""The injector simulator: the reference's interface, its sanity ranges, and the physics it claims."""

from __future__ import annotations

import math

import pytest
import torch

from models.injector import (
    INJECTOR_INPUTS,
    INJECTOR_OUTPUTS,
    LCLS_OBJECTIVE,
    NINE_D_RANGES,
    THIRTEEN_D_RANGES,
    InjectorSimulator,
)
from models.injector.channels import SOLENOID, XRMS, YRMS
from service.expression import Expression

SIM = InjectorSimulator()
NAMES = SIM.input_names


def _at(**columns: torch.Tensor) -> torch.Tensor:
    """Defaults, with the given input columns (by index name 'i<k>') replaced; batched like the columns."""
    n = max(len(v) for v in columns.values())
    x = SIM.defaults().repeat(n, 1)
    for key, value in columns.items():
        x[:, int(key[1:])] = value
    return x


def test_interface_is_the_references():
    assert len(INJECTOR_INPUTS) == 16
    assert NAMES[0] == "CAMR:IN20:186:R_DIST" and NAMES[3] == SOLENOID and NAMES[15] == "QUAD:IN20:525:BCTRL"
    solenoid = INJECTOR_INPUTS[3]
    assert (solenoid.unit, solenoid.low, solenoid.high, solenoid.default) == ("kG*m", 0.3774, 0.4984, 0.47797)
    assert [c.name for c in INJECTOR_INPUTS if c.fixed] == [
        "FBCK:BCI0:1:CHRG_S", "ACCL:IN20:300:L0A_ADES", "ACCL:IN20:400:L0B_ADES"
    ]
    assert [c.name for c in INJECTOR_OUTPUTS] == [XRMS, YRMS, "sigma_z", "norm_emit_x", "norm_emit_y"]
    assert set(NINE_D_RANGES) <= set(THIRTEEN_D_RANGES) <= set(NAMES)
    assert len(NINE_D_RANGES) == 9 and len(THIRTEEN_D_RANGES) == 13
    assert all(lo < hi for lo, hi in THIRTEEN_D_RANGES.values())


def test_defaults_land_in_the_reference_ranges():
    y = SIM.evaluate({})
    assert 0.5e-6 <= y["norm_emit_x"] <= 0.6e-6 and 0.5e-6 <= y["norm_emit_y"] <= 0.6e-6
    # sizes of a few hundred µm (the reference's surrogate: 300 and 125 µm; this model: ~610 and ~470)
    assert 100 < y[XRMS] < 1000 and 100 < y[YRMS] < 1000
    # bunch length: the flat-top (1.65 × FWHM) and its rise in quadrature, barely changed by L0A
    flat_top = 1.855e-12 * 1.65
    expected = 299_792_458.0 * math.sqrt(flat_top**2 / 12 + 0.1e-12**2)
    assert y["sigma_z"] == pytest.approx(expected, rel=0.02)


def test_uniform_random_inputs_give_mostly_sub_mm_to_mm_beams():
    lo = torch.tensor([c.low for c in INJECTOR_INPUTS], dtype=torch.float64)
    hi = torch.tensor([c.high for c in INJECTOR_INPUTS], dtype=torch.float64)
    x = lo + (hi - lo) * torch.rand(300, 16, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    y = SIM(x)
    inside = ((y[:, :2] > 50) & (y[:, :2] < 5000)).double().mean(0)
    assert (inside > 0.75).all(), inside  # measured 0.84–0.94 over seeds 0–2 (500 samples)
    assert torch.isfinite(y).all() and (y > 0).all()


def test_focusing_scan_of_the_last_quad_has_a_waist():
    scan = torch.linspace(-7.558, -1.080, 41, dtype=torch.float64)
    y = SIM(_at(i15=scan))[:, 1]
    i = int(y.argmin())
    assert 0 < i < len(scan) - 1
    assert y[0] > 2 * y[i] and y[-1] > 2 * y[i]


def test_solenoid_compensates_emittance_near_its_default():
    scan = torch.linspace(0.3774, 0.4984, 13, dtype=torch.float64)
    eps = SIM(_at(i3=scan))[:, 3]
    i = int(eps.argmin())
    assert 0 < i < len(scan) - 1
    assert abs(scan[i] - 0.478) < 0.02
    assert eps[0] > 2 * eps[i]  # far from compensation the projected emittance grows


def _linear(**kw) -> InjectorSimulator:
    return InjectorSimulator(n_slices=1, **kw)


def test_without_space_charge_the_thermal_emittance_is_conserved_to_the_screen():
    # one slice, no charge: only linear optics and acceleration act; εn = σ_cathode √(MTE / mc²)
    x = _at(i2=torch.tensor([1e-12]), i5=torch.tensor([0.0]), i4=torch.tensor([0.0]))
    y = _linear()(x)[0]
    thermal = 423.87e-6 * math.sqrt(0.4 / 0.51099895e6)
    assert y[3].item() == pytest.approx(thermal, rel=1e-6)
    assert y[4].item() == pytest.approx(thermal, rel=1e-6)


def test_skew_quad_couples_the_planes_and_normal_quad_only_inside_the_solenoid():
    sim = _linear()
    thermal = 423.87e-6 * math.sqrt(0.4 / 0.51099895e6)
    pair = torch.tensor([0.021, -0.021], dtype=torch.float64)
    zero = torch.zeros(2, dtype=torch.float64)
    off = dict(i2=torch.full((2,), 1e-12), i3=zero)  # no charge, solenoid off
    normal = sim(_at(**off, i4=pair, i5=zero))
    skew = sim(_at(**off, i4=zero, i5=pair))
    torch.testing.assert_close(normal[:, 3:], torch.full_like(normal[:, 3:], thermal), rtol=1e-6, atol=0)
    assert (skew[:, 3:] > 1.05 * thermal).all()  # projected emittance grows once x and y mix
    # with SOL1 on, its rotation turns a normal quad inside it into a partly skew one
    normal_in_solenoid = sim(_at(i2=torch.full((2,), 1e-12), i4=pair, i5=zero))
    assert (normal_in_solenoid[:, 3:] > 1.05 * thermal).all()


def test_off_crest_l0a_grows_emittance_and_energy_spread_effects():
    phases = torch.tensor([-25.0, 0.0], dtype=torch.float64)
    y = SIM(_at(i7=phases))
    assert (y[0, 3:] > y[1, 3:]).all()


def test_batched_shapes_and_bad_shape():
    x = SIM.defaults().expand(2, 3, 16)
    assert SIM(x).shape == (2, 3, 5)
    with pytest.raises(ValueError, match="16"):
        SIM(torch.zeros(4, 15, dtype=torch.float64))


def test_objective_is_differentiable_through_the_simulator():
    objective = Expression(LCLS_OBJECTIVE, ["sx", "sy"])
    idx = [NAMES.index(n) for n in NINE_D_RANGES]

    def f(u: torch.Tensor) -> torch.Tensor:
        x = SIM.defaults().expand(u.shape[0], 16).clone()
        x[:, idx] = u
        y = SIM(x)
        return objective({"sx": y[:, 0], "sy": y[:, 1]})

    u = SIM.defaults()[idx][None].clone().requires_grad_(True)
    (g,) = torch.autograd.grad(f(u).sum(), u)
    h = 1e-6
    for j in (0, 2, 8):  # solenoid, skew quad, QE04: central differences
        e = torch.zeros_like(u)
        e[0, j] = h
        fd = (f(u + e) - f(u - e)).item() / (2 * h)
        assert g[0, j].item() == pytest.approx(fd, rel=1e-4, abs=1e-6)


def test_best_of_the_nine_variable_problem_is_a_few_tens_of_um():
    # gradient descent through the simulator from the defaults, inside the 9-D box
    names = list(NINE_D_RANGES)
    idx = [NAMES.index(n) for n in names]
    lo = torch.tensor([NINE_D_RANGES[n][0] for n in names], dtype=torch.float64)
    hi = torch.tensor([NINE_D_RANGES[n][1] for n in names], dtype=torch.float64)
    start = ((SIM.defaults()[idx] - lo) / (hi - lo)).clamp(0.02, 0.98)
    noise = torch.randn(8, 9, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    u = torch.logit(start.repeat(8, 1)) + noise
    u.requires_grad_(True)
    opt = torch.optim.Adam([u], lr=0.1)
    for _ in range(60):
        x = SIM.defaults().repeat(8, 1)
        x[:, idx] = lo + (hi - lo) * torch.sigmoid(u)
        y = SIM(x)
        f = (torch.sqrt(y[:, 0] ** 2 + y[:, 1] ** 2) + (y[:, 0] - y[:, 1]).abs()) * 1e-3
        opt.zero_grad()
        f.sum().backward()
        opt.step()
    best = int(f.argmin())
    assert 0.04 < f[best].item() < 0.08  # mm; the reference: 0.05–0.06, both sizes ≈ 35 µm
    assert 25 < y[best, 0].item() < 60 and 25 < y[best, 1].item() < 60
