"""The daemon's online recalibration (service.daemon.wiring.recalibrate) fits the terms a run config names."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from models.fel73.mismatch import calibration_errors
from models.mismatch import MismatchedModel
from models.registry import simulator_of
from service.config import RunConfig
from service.daemon import wiring
from service.site_files import example_config
from service.store.db import Evaluation

ENERGY_PV = "GDET:FEE1:241:ENRC"


def _fel73_config(**recalibration) -> RunConfig:
    cfg = RunConfig.from_yaml(example_config("fel73"))
    prior = cfg.prior.model_copy(update={"model": "sim:fel73", "recalibrate_every": 5, **recalibration})
    return cfg.model_copy(update={"prior": prior})


def test_a_physics_prior_with_quad_scale_errors_is_recalibrated_by_per_quad_scales():
    """The fel73 machine's errors are quad calibration scales: 3 random settings and 5 near the design,
    noise-free. Measured: the machine gives 0.70 mJ at the nominal design, 2.04 mJ at the recalibrated one."""
    cfg = _fel73_config(recalibrate_terms=("input_scales",), recalibrate_l2=1.0)
    nominal = simulator_of("sim:fel73")
    machine = MismatchedModel(nominal, calibration_errors()).eval()
    design = nominal.defaults()
    g = torch.Generator().manual_seed(0)
    low, high = (torch.tensor([c.low for c in nominal.inputs]), torch.tensor([c.high for c in nominal.inputs]))
    random = low + (high - low) * torch.rand(3, len(low), generator=g, dtype=torch.float64)
    near = design * (1 + 0.03 * torch.randn(5, len(low), generator=g, dtype=torch.float64))
    names = [v.name for v in cfg.variables]
    with torch.no_grad():
        x = torch.cat([random, near])
        energy = machine(x)[:, nominal.output_names.index(ENERGY_PV)]
    evaluations = [
        Evaluation(idx=i, step=i, kind="step", x=dict(zip(names, xi.tolist())), objective=float(e), observed=True,
                   channel_values={ENERGY_PV: float(e)})
        for i, (xi, e) in enumerate(zip(x, energy))
    ]
    prior, _, report = wiring.recalibrate(cfg, nominal, evaluations)
    scales = prior.model.input_scale.detach()
    assert report.n_samples == 8 and report.loss_after < report.loss_before
    assert bool((prior.model.input_offset == 0).all())  # only the named term was fitted
    with torch.no_grad():
        at_design, at_recalibrated = float(machine(design)[0]), float(machine(design / scales)[0])
    assert at_recalibrated > 1.5 * at_design, (at_design, at_recalibrated)


def test_an_unknown_recalibration_term_is_refused_by_name():
    config = {**_fel73_config().model_dump(), "prior": {"model": "sim:fel73", "recalibrate_terms": ["input_gains"]}}
    with pytest.raises(ValidationError, match="recalibrate_terms"):
        RunConfig.model_validate(config)
