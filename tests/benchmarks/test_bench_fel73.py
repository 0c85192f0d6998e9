"""The fel73 campaign: its world as documented, a 2-run × 2-step smoke, online recalibration."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from benchmarks.campaign.loop import Measure, _calibrated_prior
from benchmarks.campaign.report import write_campaign
from benchmarks.campaign.runner import _world, run_campaign
from benchmarks.campaign.scenarios import FEL73_VARIANTS, get_scenario
from models.fel73 import PULSE_ENERGY

pytestmark = pytest.mark.timeout(240)

ARMS = ["constant prior", "NN prior", "Cheetah prior (nominal)"]


def test_the_world_is_the_miscalibrated_tracking_and_every_prior_is_nominal():
    from models.fel73.training import Fel73Training

    world = _world("fel73")
    assert len(world.variable_names) == 73 and world.constants == {}
    assert world.notes["design_on_machine_mJ"] < 0.5 * world.notes["design_on_nominal_mJ"]  # 0.70 vs 2.30
    assert (world.initial_points(1) == world.initial_points(1)).all() and world.initial_points(1).shape == (3, 73)
    assert not (world.initial_points(1) == world.initial_points(2)).all()
    assert FEL73_VARIANTS == Fel73Training().variant_samples  # the arms are the shipped variants


@pytest.mark.slow  # 29 s here, most of it the Cheetah prior's steps; tests/fel73 runs the fast arms
def test_a_two_run_two_step_campaign(tmp_path):
    scenario = get_scenario("fel73")
    results = run_campaign(scenario, runs=2, steps=2, arms=ARMS, workers=0, progress=False)
    assert [r.get("error") for r in results] == [None] * 6
    for r in results:
        assert len(r["best"]) == 3 and len(r["y"]) == 5 and np.all(np.diff(r["best"]) >= 0)
    for run in range(2):  # common random numbers: every arm starts from the same 3 settings
        starts = [r["x"][:3] for r in results if r["run"] == run]
        assert all(s == starts[0] for s in starts)
    config = {"runs": 2, "steps": 2, "arms": ARMS, "seed": 0, "workers": 0, "scheduler": "LocalCluster"}
    paths = write_campaign(scenario, _world("fel73"), results, config, wall_s=1.0, out=tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert [row["arm"] for row in doc["summary"]] == ARMS and "vs_constant" in doc["summary"][1]
    ablation = [a for a in doc["config"]["arms_spec"] if a["settings"].get("prior_optimum_starts") is False]
    variants = [f"NN prior, {n} samples, no prior-optimum starts" for n in FEL73_VARIANTS]
    assert [a["label"] for a in ablation] == ["NN prior, no prior-optimum starts", *variants]
    assert paths["png"].read_bytes()[:4] == b"\x89PNG"


def test_recalibration_on_a_runs_points_moves_the_cheetah_priors_optimum_towards_the_machines():
    """What the recalibrated arm does every 5 steps, on 8 points: 3 random settings and 5 near the nominal
    design. Measured: the machine gives 0.70 mJ at the nominal optimum, 2.04 mJ at the recalibrated one."""
    world = _world("fel73")
    nominal = world.load_prior("sim")
    measure = Measure(world.machine, world.variable_names, world.constants, world.aliases, world.expression,
                      noise=0.05, seed=3)
    design = nominal.defaults()
    g = torch.Generator().manual_seed(0)
    near = design * (1 + 0.03 * torch.randn(5, 73, generator=g, dtype=torch.float64))
    history = [measure(dict(zip(world.variable_names, x.tolist()))) for x in torch.cat([world.initial_points(5), near])]
    prior = _calibrated_prior(world, nominal, history)
    scales = prior.model.input_scale.detach()
    with torch.no_grad():
        nominal_optimum = float(world.machine(design)[0])
        calibrated_optimum = float(world.machine(design / scales)[0])
    assert prior.model.output_names == nominal.output_names and PULSE_ENERGY in prior.model.output_names
    assert calibrated_optimum > 1.5 * nominal_optimum, (nominal_optimum, calibrated_optimum)
