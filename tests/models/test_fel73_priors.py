"""fel73 as a registry machine and as priors: the entry, the calibration errors, the NN training, the run config."""

from __future__ import annotations

import math

import pytest
import torch
import yaml

from models.fel73 import FEL73_INPUTS, PULSE_ENERGY, Fel73Simulator
from models.fel73.mismatch import calibration_errors
from models.fel73.mismatch import main as mismatch_main
from models.mismatch import Mismatch, MismatchedModel
from models.registry import machine, simulator_of
from service.config import RunConfig
from service.engine import ObjectivePrior
from service.site_files import CONFIGS

CONFIG = CONFIGS / "fel73.yaml"  # shipped as package data, listed by the daemon's CONFIGS


@pytest.fixture(scope="module")
def sim() -> Fel73Simulator:
    torch.set_num_threads(1)
    return Fel73Simulator()


def test_the_registry_entry_simulates_and_the_ioc_serves_the_tracking_itself():
    entry = machine("fel73")
    assert isinstance(entry.simulate(), Fel73Simulator) and isinstance(simulator_of("sim:fel73"), Fel73Simulator)
    assert entry.surrogate_name() == "fel73" and entry.trainer == "models.fel73.training:train"
    assert isinstance(entry.served_model(), Fel73Simulator)  # even though the NN surrogate is shipped
    assert PULSE_ENERGY in entry.beam_loss_outputs
    from service.daemon.cli import _machine_spec

    assert _machine_spec("sim:fel73") == "sim:fel73"  # heron serve --machine sim:fel73


def test_calibration_errors_are_seeded_per_quad_scales_of_a_few_percent(sim, capsys):
    errors = calibration_errors()
    assert errors == calibration_errors() and errors != calibration_errors(seed=1)
    scales = torch.tensor([errors.input_scale[c.name] for c in FEL73_INPUTS])
    assert len(scales) == 73 and 0.02 < float(scales.std()) < 0.04 and abs(float(scales.mean()) - 1) < 0.01
    machine_ = MismatchedModel(sim, errors)
    design = sim.defaults()
    with torch.no_grad():
        on_machine = float(machine_(design)[0])
        rematched = float(machine_(design / machine_.input_scale)[0])  # the machine's own design
    # measured: 0.700 mJ at the nominal design (2.298 mJ on the model), 2.298 mJ at design / scale
    assert 0.3 < on_machine < 1.5 and rematched == pytest.approx(sim.outputs[0].default, rel=1e-9)
    assert mismatch_main(["--sigma", "0.03", "--seed", "73"]) == 0
    assert Mismatch.model_validate(yaml.safe_load(capsys.readouterr().out)) == errors
    with pytest.raises(ValueError, match="sigma"):
        calibration_errors(sigma=-0.1)


def test_quick_training_writes_loadable_models_with_their_accuracy(tmp_path):
    from models.fel73.training import Fel73Training, settings_mixture, train_fel73
    from models.io import load_model

    config = Fel73Training.quick()
    report = train_fel73(config, tmp_path, progress=False)
    names = ["fel73", *(f"fel73_samples_{n}" for n in config.variant_samples)]
    assert [m.name for m in report.models] == names
    for name in names:
        model = load_model(tmp_path / name / "model.yaml")
        assert model.input_names == [c.name for c in FEL73_INPUTS] and model.output_names == [PULSE_ENERGY]
        y = model(settings_mixture(50, seed=9))
        assert y.shape == (50, 1) and bool(((y >= 0) & (y <= 3.0)).all())  # the sigmoid's 0 … 3 mJ
    for row in report.models:
        assert row.box["mae"] is not None and row.box["mae"] > 0 and math.isfinite(row.design_mJ)
    assert 0.05 < report.lasing_fraction["box"] < 0.2  # 10 % of the box lases (README)
    assert report.lasing_fraction["near"] > 0.3
    assert (tmp_path / "fel73" / "accuracy.png").read_bytes()[:4] == b"\x89PNG"
    assert "| fel73 |" in (tmp_path / "fel73" / "accuracy.md").read_text()


def test_the_mixture_is_half_uniform_half_towards_the_design():
    from models.fel73.training import settings_mixture

    x = settings_mixture(4000, seed=0)
    low = torch.tensor([c.low for c in FEL73_INPUTS])
    high = torch.tensor([c.high for c in FEL73_INPUTS])
    design = torch.tensor([c.default for c in FEL73_INPUTS])
    assert bool(((x >= low) & (x <= high)).all()) and torch.equal(x, settings_mixture(4000, seed=0))
    distance = ((x - design) / (high - low)).abs().amax(-1)  # uniform: the largest of 73 is near 0.5
    assert 0.4 < float((distance > 0.45).double().mean()) < 0.6


def test_the_run_config_tunes_every_quad_over_its_range_towards_the_pulse_energy():
    cfg = RunConfig.from_yaml(CONFIG)
    assert [v.name for v in cfg.variables] == [c.name for c in FEL73_INPUTS]
    for v, c in zip(cfg.variables, FEL73_INPUTS):
        margin = (c.high - c.low) * 1e-3  # the shipped configs' bounds lie 0.1 % of the range inside it
        assert c.low < v.low <= c.low + 1.1 * margin and c.high - 1.1 * margin <= v.high < c.high
        assert v.unit == "kG"
        assert v.max_travel == pytest.approx((c.high - c.low) / 4, abs=1e-4)  # the design is 2 steps from anywhere
    assert cfg.objective.pvs == {"E": PULSE_ENERGY} and cfg.objective.direction == "maximize"
    assert cfg.acquisition.kind == "ei" and cfg.initial.kind == "random" and cfg.initial.n == 3
    assert cfg.prior.model == "fel73" and cfg.prior.weight.kind == "fixed"


def test_the_cheetah_prior_goes_through_the_prior_contract(sim):
    """`prior.model: sim:fel73` is the tracking itself: an ObjectivePrior of it, differentiable."""
    from service.daemon.wiring import load_prior_model, objective_prior

    cfg = RunConfig.model_validate({**RunConfig.from_yaml(CONFIG).model_dump(), "prior": {"model": "sim:fel73"}})
    prior = objective_prior(cfg, load_prior_model(cfg))
    assert isinstance(prior, ObjectivePrior)
    x = sim.defaults()[None].clone().requires_grad_(True)
    value = prior(x)
    value.sum().backward()
    assert float(value.detach()) == pytest.approx(sim.outputs[0].default) and bool(torch.isfinite(x.grad).all())
