"""The injector simulator: the reference's interface, its landscape and sanity ranges, the physics it claims."""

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
    gun,
)
from models.injector.channels import SOLENOID, XRMS, YRMS
from models.injector.impact_check import IMPACT_T_ENVELOPE, envelope
from models.injector.landscape import REFERENCE, best_of_box, box_inputs, landscape
from models.injector.simulator import (
    FWHM_TO_TUKEY,
    Gun,
    Lattice,
    truncated_gaussian_rms,
)
from service.expression import Expression

SIM = InjectorSimulator()
NAMES = SIM.input_names
MC2_EV = 0.51099895e6


def _at(sim: InjectorSimulator = SIM, **columns: torch.Tensor) -> torch.Tensor:
    """Defaults, with the given input columns (by index name 'i<k>') replaced; batched like the columns."""
    n = max(len(v) for v in columns.values())
    x = sim.defaults().repeat(n, 1)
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


def test_defaults_are_near_the_references_and_the_output_channels_say_so():
    y = SIM.evaluate({})
    # measured 262 / 143 µm (the reference's surrogate: 305 / 124), εn 0.94 / 1.09 µm (its 0.5–0.6)
    assert 244 < y[XRMS] < 366 and 99 < y[YRMS] < 149  # the reference's ± 20 %
    assert 0.85e-6 < y["norm_emit_x"] < 1.05e-6 and 0.95e-6 < y["norm_emit_y"] < 1.2e-6
    for channel in INJECTOR_OUTPUTS:
        assert y[channel.name].item() == pytest.approx(channel.default, rel=0.02)


def test_nine_variable_box_is_within_the_references_margins():
    # measured with 1000 samples, seeds 0-2: median 1.55-1.73, p95 5.86-6.11 mm, 97-98 % in 0.05-5 mm
    t = landscape(SIM, 9, n=1000, seed=0)
    assert abs(t["median"] / REFERENCE[9]["median"] - 1) < 0.3
    assert abs(t["95%"] / REFERENCE[9]["95%"] - 1) < 0.3
    assert t["in_range"] > 0.9


def test_wider_boxes_are_within_the_references_margins():
    # seeds 0-2, 1000 samples: 11-box median 4.14-4.34, p95 8.05-8.14 mm; 13-box 4.22-4.57, 8.04-8.13 mm
    # (the reference: 3.76 / 10.3 and 3.63 / 9.47); 98-99 % in range (the reference: 90-92 %)
    for box in (11, 13):
        t = landscape(SIM, box, n=1000, seed=0)
        assert abs(t["median"] / REFERENCE[box]["median"] - 1) < 0.3
        assert abs(t["95%"] / REFERENCE[box]["95%"] - 1) < 0.3
        assert t["in_range"] > 0.9


def test_solenoid_compensates_emittance_near_its_default():
    scan = torch.linspace(0.3774, 0.4984, 23, dtype=torch.float64)
    with torch.no_grad():
        eps = SIM(_at(i3=scan))[:, 3]
    i = int(eps.argmin())
    assert 0 < i < len(scan) - 1
    assert abs(scan[i] - 0.478) < 0.015  # measured: 0.476
    assert eps[0] > 2 * eps[i]  # far from compensation the projected emittance grows (measured 2.5×)


def test_focusing_scan_of_the_last_quad_has_a_waist():
    scan = torch.linspace(-7.558, -1.080, 41, dtype=torch.float64)
    with torch.no_grad():
        y = SIM(_at(i15=scan))[:, 1]
    i = int(y.argmin())
    assert 0 < i < len(scan) - 1
    assert y[0] > 2 * y[i] and y[-1] > 2 * y[i]


def test_gun_is_scaled_on_its_crest_and_launched_below_it():
    assert math.degrees(SIM.crest_phase) == pytest.approx(48.8, abs=0.5)
    mte = SIM.gun.mte_ev
    crest = gun.exit_energy(SIM.gun_field, torch.tensor([SIM.crest_phase], dtype=torch.float64), mte, 96)
    launch = gun.exit_energy(SIM.gun_field, torch.tensor([SIM.gun_phase], dtype=torch.float64), mte, 96)
    assert crest.item() == pytest.approx(SIM.gun.crest_energy_mev * 1e6, rel=1e-6)
    assert 5.7e6 < launch.item() < crest.item()  # measured 6.03 MeV at 35.9°
    assert 110e6 < SIM.gun_field < 135e6  # V/m on the cathode, as the LCLS gun's ~120 MV/m


def _linear(**kw) -> InjectorSimulator:
    # without SOL1 the beam grows to the quads' bores, which would cut it: no apertures here
    return InjectorSimulator(n_slices=1, space_charge=False, apertures=False, **kw)


def test_without_space_charge_the_thermal_emittance_is_conserved_to_the_screen():
    # one slice: the gun's RF, SOL1 in its Larmor frame, the linacs and the quads are all linear
    x = _at(i4=torch.tensor([0.0]), i5=torch.tensor([0.0]))
    y = _linear()(x)[0]
    thermal = 423.87e-6 * truncated_gaussian_rms(SIM.gun.laser_cutoff_sigmas) * math.sqrt(SIM.gun.mte_ev / MC2_EV)
    assert truncated_gaussian_rms(1.5) == pytest.approx(0.677, abs=1e-3)
    assert y[3].item() == pytest.approx(thermal, rel=1e-6)
    assert y[4].item() == pytest.approx(thermal, rel=1e-6)


def test_skew_quad_couples_the_planes_and_normal_quad_only_inside_the_solenoid():
    sim = _linear()
    thermal = 423.87e-6 * truncated_gaussian_rms(SIM.gun.laser_cutoff_sigmas) * math.sqrt(SIM.gun.mte_ev / MC2_EV)
    pair = torch.tensor([0.021, -0.021], dtype=torch.float64)
    zero = torch.zeros(2, dtype=torch.float64)
    normal = sim(_at(i3=zero, i4=pair, i5=zero))  # SOL1 off
    skew = sim(_at(i3=zero, i4=zero, i5=pair))
    torch.testing.assert_close(normal[:, 3:], torch.full_like(normal[:, 3:], thermal), rtol=1e-6, atol=0)
    assert (skew[:, 3:] > 1.05 * thermal).all()  # projected emittance grows once x and y mix
    # with SOL1 on, its rotation turns a normal quad inside it into a partly skew one
    assert (sim(_at(i4=pair, i5=zero))[:, 3:] > 1.05 * thermal).all()


def test_the_gun_bunches_a_pulse_launched_below_crest_and_space_charge_lengthens_it():
    t = torch.linspace(-0.5, 0.5, 20001, dtype=torch.float64)
    ratio = Gun().tukey_ratio
    taper = ((t.abs() - (1 - ratio) / 2) / (ratio / 2)).clamp(0, 1)
    profile = torch.where(t.abs() <= (1 - ratio) / 2, 1.0, 0.5 * (1 + torch.cos(math.pi * taper)))
    laser = math.sqrt(float((profile * t**2).sum() / profile.sum())) * 1.855e-12 * FWHM_TO_TUKEY * 299_792_458.0
    without = InjectorSimulator(space_charge=False).evaluate({})["sigma_z"].item()
    with_charge = SIM.evaluate({})["sigma_z"].item()
    assert without < 0.7 * laser  # measured 0.58: the head, launched earlier, gains less
    assert with_charge > 2.5 * without  # measured 3.5: the longitudinal field debunches it


def test_apertures_cut_a_beam_blown_up_by_the_quads():
    # an 11-box sample whose beam grows to ~7 mm rms in QE03 (measured: σx 4.6 mm at OTR2, 15 mm without)
    x = torch.tensor([[423.87, 1.855, 0.25, 0.4908, 0.0186, 0.0206, 58.0, -4.7841, 70.0, -21.5865, -3.4655, 2.3425,
                       -6.9379, -0.4366, 7.4377, -2.484]], dtype=torch.float64)
    with torch.no_grad():
        cut, free = SIM(x)[0], InjectorSimulator(apertures=False)(x)[0]
    assert cut[0] < 0.9 * free[0] and cut[3] < free[3]


def test_a_beam_pipe_bounds_the_screens_sizes_and_leaves_the_defaults_beam_alone():
    # a square cut at ±a leaves at most a²/3 of variance: a = 10 mm · √π/2 bounds the rms at 5.1 mm
    assert SIM.lattice.beam_pipe_radius == 0.010
    unpiped = InjectorSimulator(lattice=Lattice(beam_pipe_radius=None))
    x = box_inputs(13, 400, seed=3)
    with torch.no_grad():
        free, cut = unpiped(x), SIM(x)
        at_defaults = SIM(SIM.defaults()[None]), unpiped(SIM.defaults()[None])
    bound = 10e3 * math.sqrt(math.pi) / 2 / math.sqrt(3)  # µm
    assert free[:, :2].max() > 2 * bound  # the samples include beams far wider than the pipe (measured 35 mm)
    assert cut[:, :2].max() < math.hypot(bound, SIM.screen_resolution_um)
    # the beam at the defaults stays within a few mm everywhere: the pipe cuts nothing of note (measured 3e-6)
    torch.testing.assert_close(*at_defaults, rtol=1e-5, atol=0.0)


def test_cathode_to_l0a_follows_the_public_impact_t_run_with_the_public_facts_gun_and_its_solenoid():
    # the tracking, given the public facts' gun and cathode (6 MeV, 30°, MTE 0.414 eV) and SOL1 flat over 30 %
    # of its length (the shape IMPACT-T's envelope asks), follows the run within 15 % (measured). The
    # defaults, fitted to the landscape, do not: 0.76 mm at L0A's entrance (benchmarks/results/injector-landscape)
    gun_facts = Gun(crest_energy_mev=6.0, launch_phase_deg=30.0, mte_ev=0.414)
    env = envelope(InjectorSimulator(lattice=Lattice(solenoid_flat=0.3, beam_pipe_radius=None), gun=gun_facts))
    for z, (size, _) in IMPACT_T_ENVELOPE.items():
        assert env["x_rms_mm"][z] == pytest.approx(size, rel=0.2)
    assert env["emit_x_um"][1.485] == pytest.approx(IMPACT_T_ENVELOPE[1.485][1], rel=0.2)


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


# the best of the 9-variable box found by `python -m benchmarks.injector_landscape` (Adam, 64 starts)
NINE_BEST = {
    SOLENOID: 0.47965, "QUAD:IN20:121:BCTRL": 0.00162, "QUAD:IN20:122:BCTRL": -0.00097,
    "QUAD:IN20:361:BCTRL": -3.6640, "QUAD:IN20:371:BCTRL": 2.1865, "QUAD:IN20:425:BCTRL": -3.6058,
    "QUAD:IN20:441:BCTRL": 2.1450, "QUAD:IN20:511:BCTRL": 5.0541, "QUAD:IN20:525:BCTRL": -5.3412,
}


def test_best_of_the_nine_variable_box_is_the_references_and_gradient_descent_returns_to_it():
    y = SIM.evaluate(NINE_BEST)
    f = (torch.sqrt(y[XRMS] ** 2 + y[YRMS] ** 2) + (y[XRMS] - y[YRMS]).abs()).item() * 1e-3
    assert 0.045 < f < 0.06  # mm; measured 0.051 (the reference: 0.05-0.06, both sizes ≈ 35 µm)
    assert 32 < y[XRMS] < 42 and 32 < y[YRMS] < 42  # measured 36 / 36 µm (30 µm screen resolution included)
    # from the last three main quads 5 % off (f 0.38 mm), 12 Adam steps through the simulator come back
    box = {name: (value, value) for name, value in NINE_BEST.items()}
    for name in ("QUAD:IN20:441:BCTRL", "QUAD:IN20:511:BCTRL", "QUAD:IN20:525:BCTRL"):
        box[name] = (NINE_BEST[name] * 0.95, NINE_BEST[name] * 1.05) if NINE_BEST[name] > 0 else \
            (NINE_BEST[name] * 1.05, NINE_BEST[name] * 0.95)
    off = SIM.evaluate({**NINE_BEST, **{n: hi for n, (lo, hi) in box.items() if lo != hi}})
    f_off = (torch.sqrt(off[XRMS] ** 2 + off[YRMS] ** 2) + (off[XRMS] - off[YRMS]).abs()).item() * 1e-3
    best = best_of_box(SIM, box, starts=2, steps=12, seed=0)
    assert f_off > 0.3 and best["f"] < 0.08  # measured: off 0.385; 0.058 and 0.063 mm from seeds 0 and 1
