"""The CI smoke of fel73 (issue 15), in seconds: the shipped run config run by the daemon's run loop on the
simulated fel73 machine for 2 steps, and a 2-run × 2-step campaign of the constant and NN priors.

The same over Channel Access (the IOC and the daemon as processes) and the campaign with the Cheetah prior
take a minute or more on a 2-core box: test_fel73_served.py and tests/benchmarks/test_bench_fel73.py,
marked slow (`pytest -m slow`)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
import yaml

from benchmarks.campaign.runner import run_campaign
from benchmarks.campaign.scenarios import get_scenario
from models.fel73 import FEL73_INPUTS, PULSE_ENERGY
from models.registry import machine as registry_machine
from service.daemon.runner import Runner
from service.machine import SimMachine
from service.site_files import CONFIGS
from service.store import RunStore

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_daemon_runs_the_shipped_config_on_the_simulated_machine_for_two_steps(tmp_path):
    config = yaml.safe_load((CONFIGS / "fel73.yaml").read_text())
    config["steps"] = 2
    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "fel73.yaml").write_text(yaml.safe_dump(config))
    sim = SimMachine(registry_machine("fel73").served_model(), clock=time.monotonic)
    design = {c.name: c.default for c in FEL73_INPUTS}
    assert sim.read([PULSE_ENERGY])[PULSE_ENERGY].value == pytest.approx(2.298, rel=1e-3)  # it lases at the design
    runner = Runner(RunStore(tmp_path / "runs.sqlite"), configs, lambda: sim)
    runner.start()
    try:
        ok, msg = runner.command("START", "fel73")
        assert ok, msg
        deadline = time.monotonic() + 90
        while runner.status().state not in ("DONE", "FAULT") and time.monotonic() < deadline:
            time.sleep(0.02)
        status = runner.status()
        assert status.state == "DONE", status.msg
        evaluations = runner.store.evaluations(runner.store.run().id)
    finally:
        runner.close()
    assert [e.kind for e in evaluations] == ["initial"] * 3 + ["step"] * 2
    assert all(math.isfinite(e.objective) for e in evaluations)
    # the NN prior's first step, a quarter range per quad (max_travel) towards its optimum, beats the random
    # starts (measured: 2.09 mJ after 1.20, 0.0 and 0.0 mJ; the design gives 2.30)
    assert evaluations[3].objective > 1.5 > max(e.objective for e in evaluations[:3])
    restored = {n: r.value for n, r in sim.read(list(design)).items()}
    assert restored == pytest.approx(design, abs=1e-9)  # the end action: restore the operator's setting


def test_a_two_run_two_step_campaign_of_the_constant_and_nn_priors():
    arms = ["constant prior", "NN prior"]
    results = run_campaign(get_scenario("fel73"), runs=2, steps=2, arms=arms, workers=0, progress=False)
    assert [(r["arm"], r["run"], r.get("error")) for r in results] == [(a, i, None) for a in arms for i in range(2)]
    for r in results:
        assert len(r["y"]) == 5 and len(r["best"]) == 3 and np.all(np.diff(r["best"]) >= 0)
    by_arm = {a: [r for r in results if r["arm"] == a] for a in arms}
    assert [r["x"][:3] for r in by_arm["constant prior"]] == [r["x"][:3] for r in by_arm["NN prior"]]
