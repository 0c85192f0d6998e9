"""The CI smoke of fel73: the machine through the registry and a 2-run × 2-step campaign of the
constant and NN priors. The daemon's 2-step run over Channel Access is in test_fel73_served.py; the
campaign with the Cheetah prior (tests/benchmarks/test_bench_fel73.py) is marked slow (`pytest -m slow`)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from benchmarks.campaign.runner import run_campaign
from benchmarks.campaign.scenarios import get_scenario
from models.fel73 import FEL73_INPUTS, PULSE_ENERGY
from models.registry import machine as registry_machine
from service.machine import SimMachine

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_machine_through_the_registry_lases_at_the_design_and_rarely_at_random():
    sim = SimMachine(registry_machine("fel73").served_model(), clock=time.monotonic)
    assert sim.read([PULSE_ENERGY])[PULSE_ENERGY].value == pytest.approx(2.298, rel=1e-3)
    model = registry_machine("fel73").simulate()
    g = torch.Generator().manual_seed(0)
    low, high = (torch.tensor([getattr(c, k) for c in FEL73_INPUTS], dtype=torch.float64) for k in ("low", "high"))
    with torch.no_grad():
        energy = model(low + (high - low) * torch.rand(200, 73, generator=g, dtype=torch.float64))[:, 0]
    assert energy.isfinite().all() and 0.02 < float((energy > 0.1).double().mean()) < 0.25  # README: 10.3 %


def test_a_two_run_two_step_campaign_of_the_constant_and_nn_priors():
    arms = ["constant prior", "NN prior"]
    results = run_campaign(get_scenario("fel73"), runs=2, steps=2, arms=arms, workers=0, progress=False)
    assert [(r["arm"], r["run"], r.get("error")) for r in results] == [(a, i, None) for a in arms for i in range(2)]
    for r in results:
        assert len(r["y"]) == 5 and len(r["best"]) == 3 and np.all(np.diff(r["best"]) >= 0)
    by_arm = {a: [r for r in results if r["arm"] == a] for a in arms}
    assert [r["x"][:3] for r in by_arm["constant prior"]] == [r["x"][:3] for r in by_arm["NN prior"]]
