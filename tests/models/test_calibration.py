"""Calibration layers: recover a known miscalibration from noisy samples; frozen base; files."""

from __future__ import annotations

import pytest
import torch
import yaml

from models.calibration import CalibratedModel
from models.injector import NINE_D_RANGES, InjectorSimulator
from models.io import load_shipped

SOL, QUAD = "SOLN:IN20:121:BCTRL", "QUAD:IN20:525:BCTRL"
SIZES = ["OTRS:IN20:571:XRMS", "OTRS:IN20:571:YRMS"]
AMIS_BEST = torch.tensor([83.0, 71.0, 62.0, 46.4, 50.5], dtype=torch.float64)


@pytest.fixture(scope="module")
def injector() -> InjectorSimulator:
    # coarser integration than the default (3 slices, 24 gun steps): same physics, far faster, so
    # 200-sample fits with gradients stay quick
    return InjectorSimulator(n_slices=3, gun_steps=24, solenoid_step_m=0.04, sc_step_m=0.2)


@pytest.fixture(scope="module")
def amis():
    return load_shipped("amis_14N")


def _injector_samples(sim, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """PV settings over the paper's 9-D ranges (solenoid widened to 0.46-0.50 kG·m) and the beam
    sizes of a machine whose solenoid reads 0.004 kG·m low and whose last quad is 5 % strong."""
    g = torch.Generator().manual_seed(seed)
    ranges = {**NINE_D_RANGES, SOL: (0.46, 0.50)}
    x = sim.defaults().repeat(n, 1)
    for name, (lo, hi) in ranges.items():
        x[:, sim.input_names.index(name)] = lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64)
    machine_x = x.clone()
    machine_x[:, sim.input_names.index(SOL)] += 0.004
    machine_x[:, sim.input_names.index(QUAD)] *= 1.05
    with torch.no_grad():
        sizes = sim(machine_x)[:, :2]
    return x, sizes * (1 + 0.02 * torch.randn(sizes.shape, generator=g, dtype=torch.float64))  # 2 % noise


def test_recovers_solenoid_offset_and_quad_scale(injector):
    x, y = _injector_samples(injector, 200, seed=0)
    cal = CalibratedModel(injector, input_offsets=[SOL], input_scales=[QUAD])
    report = cal.fit(x, y, output_names=SIZES, loss="log", steps=50)

    # measured over noise seeds 0-3: offset 0.00399-0.00400 kG·m, scale 1.0500-1.0502
    assert report.inputs_fitted[SOL].offset == pytest.approx(0.004, abs=3e-4)
    assert report.inputs_fitted[QUAD].scale == pytest.approx(1.05, abs=2e-3)
    assert set(report.inputs_fitted) == {SOL, QUAD}
    assert report.inputs_fitted[SOL].scale == 1.0 and report.inputs_fitted[QUAD].offset == 0.0  # masked terms
    # MAE falls to the noise (measured: by 9x to 13x)
    for name in SIZES:
        assert report.mae_after[name] < 0.4 * report.mae_before[name]
    assert report.loss_after < 0.05 * report.loss_before


def test_output_terms_adam_and_missing_measurements(amis):
    g = torch.Generator().manual_seed(0)
    x = AMIS_BEST + 30 * (torch.rand(200, 5, generator=g, dtype=torch.float64) - 0.5)
    shift = torch.tensor([0.0, 3.0, 0.0, -2.0, 0.0], dtype=torch.float64)
    with torch.no_grad():
        y = 0.9 * amis(x + shift)
    y = y + 0.01 * torch.randn(y.shape, generator=g, dtype=torch.float64)
    y[::10] = float("nan")  # not measured: ignored, not fitted to
    cal = CalibratedModel(amis, input_scales=[], output_scales=["transmission"])
    report = cal.fit(x, y, optimizer="adam", steps=300, lr=0.01)

    # measured over 5 seeds: Q2..Q5 offsets within 0.15 A, Q1 (on a flat top) within 0.8 A, scale 0.003
    offsets = torch.tensor([report.inputs_fitted[n].offset for n in amis.input_names])
    assert (offsets[1:] - shift[1:]).abs().max() < 0.5 and abs(offsets[0]) < 1.5
    assert report.outputs_fitted["transmission"].scale == pytest.approx(0.9, abs=0.01)
    assert report.mae_after["transmission"] < 0.2 * report.mae_before["transmission"]


def test_l2_holds_terms_near_identity_when_data_are_few(amis):
    g = torch.Generator().manual_seed(1)
    x = AMIS_BEST + 30 * (torch.rand(4, 5, generator=g, dtype=torch.float64) - 0.5)  # 4 samples, 10 terms
    with torch.no_grad():
        y = amis(x + 2.0)
    free = CalibratedModel(amis).fit(x, y, steps=50)
    held = CalibratedModel(amis).fit(x, y, steps=50, l2=10.0)

    def norm(report) -> float:  # what l2 penalizes: offsets in spans (100 A), scales as relative change
        return sum((t.offset / 100) ** 2 + (t.scale - 1) ** 2 for t in report.inputs_fitted.values())

    assert norm(held) < 0.8 * norm(free)  # measured: 0.63
    assert held.loss_after < 0.01 * held.loss_before  # still fits what the data say
    with pytest.raises(ValueError, match="l2 must be >= 0"):
        CalibratedModel(amis).fit(x, y, l2=-1.0)


def test_identity_at_start_frozen_base_and_usable_as_prior(amis):
    cal = CalibratedModel(amis, output_offsets=["transmission"])
    x = (AMIS_BEST + torch.randn(4, 3, 5, dtype=torch.float64)).requires_grad_(True)  # batch × q × d
    torch.testing.assert_close(cal(x), amis(x), rtol=0, atol=0)
    assert not any(p.requires_grad for p in cal.parameters())  # no gradient into base or calibration
    cal.train()
    assert not cal.base.training  # the frozen model stays in eval mode
    cal(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0  # differentiable in its inputs


def test_save_and_load_beside_the_model(tmp_path, injector, amis):
    x, y = _injector_samples(injector, 40, seed=1)
    cal = CalibratedModel(injector, input_offsets=[SOL], input_scales=[QUAD], output_scales=SIZES[:1])
    cal.fit(x, y, output_names=SIZES, loss="log", steps=5)
    path = cal.save(tmp_path / "calibration.yaml")

    loaded = CalibratedModel.load(path, injector)
    torch.testing.assert_close(loaded.input_offset, cal.input_offset)
    torch.testing.assert_close(loaded.input_scale, cal.input_scale)
    torch.testing.assert_close(loaded.output_scale, cal.output_scale)
    assert loaded.report == cal.report
    assert [t.model_dump(include={"fit_offset", "fit_scale"}) for t in loaded.terms()[0].values()] == [
        t.model_dump(include={"fit_offset", "fit_scale"}) for t in cal.terms()[0].values()
    ]
    with torch.no_grad():
        torch.testing.assert_close(loaded(x[:3]), cal(x[:3]))
    with pytest.raises(ValueError, match=r"inputs \['QUAD:IN20:525:BCTRL', 'SOLN:IN20:121:BCTRL'\] are not channels"):
        CalibratedModel.load(path, amis)
    data = yaml.safe_load(path.read_text())
    data["inputs"][SOL]["scael"] = 1.0
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="scael"):
        CalibratedModel.load(path, injector)


def test_bad_arguments_name_the_problem(amis):
    with pytest.raises(ValueError, match=r"input_offsets: unknown channels \['Q9'\]"):
        CalibratedModel(amis, input_offsets=["Q9"])
    with pytest.raises(TypeError, match="list of channel names"):
        CalibratedModel(amis, output_scales="transmission")
    cal = CalibratedModel(amis, input_offsets=[], input_scales=[])
    x = AMIS_BEST.repeat(5, 1)
    with pytest.raises(ValueError, match="nothing to fit"):
        cal.fit(x, torch.zeros(5, 1))
    cal = CalibratedModel(amis)
    with pytest.raises(ValueError, match=r"y has shape \(5, 2\)"):
        cal.fit(x, torch.zeros(5, 2))
    with pytest.raises(ValueError, match="unknown outputs"):
        cal.fit(x, torch.zeros(5, 1), output_names=["XRMS"])
    with pytest.raises(ValueError, match="positive"):
        cal.fit(x, torch.zeros(5, 1), loss="log")
