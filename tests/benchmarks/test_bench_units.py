"""The campaign's building blocks, without the engine: statistics, seeds, the simulated machine, CLI."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from benchmarks import cli
from benchmarks.campaign.loop import Measure
from benchmarks.campaign.report import runs_of_steps
from benchmarks.campaign.spec import run_seed
from benchmarks.campaign.stats import band, best_seen, significant_steps
from models.base import Channel, MachineModel


class Square(MachineModel):
    """y0 = a² + b, y1 = a, with a third input c that only the defaults fill."""

    def __init__(self):
        super().__init__(
            [
                Channel(name="a", unit="", low=-2, high=2, default=0.5),
                Channel(name="b", unit="", low=-2, high=2, default=1.0),
                Channel(name="c", unit="", low=0, high=10, default=7.0),  # a default lies in its range
            ],
            [Channel(name=n, unit="", low=-10, high=10, default=0) for n in ("y0", "y1")],
        )

    def forward(self, x):
        return torch.stack([x[..., 0] ** 2 + x[..., 1], x[..., 0] + 0 * x[..., 2]], dim=-1)


def test_best_seen_follows_direction():
    assert best_seen([3, 1, 2, 0.5], maximize=False) == [3, 1, 1, 0.5]
    assert best_seen([0.1, 0.3, 0.2], maximize=True) == [0.1, 0.3, 0.3]


def test_band_is_median_and_90_percent():
    runs = np.arange(101, dtype=float)[:, None] * np.ones((1, 3))
    b = band(runs)
    assert b["median"] == [50.0] * 3 and b["low"] == [5.0] * 3 and b["high"] == [95.0] * 3


def test_significant_steps_are_every_step_where_the_paired_median_differs():
    rng = np.random.default_rng(0)
    constant = rng.uniform(1, 2, size=(40, 6))
    arm = constant.copy()
    arm[:, 2] -= 0.5  # ahead at step 2 (minimized), in every run
    arm[:, 4] += 0.5 + rng.uniform(0, 0.1, size=40)  # behind at step 4
    arm[:3, 5] -= 0.01  # 3 runs of 40 a little better at step 5: not significant
    assert significant_steps(arm, constant, maximize=False) == {"ahead": [2], "behind": [4]}
    assert significant_steps(arm, constant, maximize=True) == {"ahead": [4], "behind": [2]}
    assert runs_of_steps([1, 2, 3, 7, 9, 10]) == "1–3, 7, 9–10" and runs_of_steps([]) == "none"


def test_run_seed_is_shared_by_arms_and_differs_by_run_and_scenario():
    seeds = {run_seed("recovery", r) for r in range(100)}
    assert len(seeds) == 100
    assert run_seed("recovery", 3) == run_seed("recovery", 3)  # any arm, any process
    assert run_seed("recovery", 3) != run_seed("imperfect-priors", 3)
    assert run_seed("recovery", 3, base_seed=1) != run_seed("recovery", 3)


def test_measure_fills_constants_and_defaults():
    m = Measure(Square(), ["a"], {"b": 2.0}, {"u": "y0", "v": "y1"}, "u - v")
    got = m({"a": 1.5})
    assert got.inputs.tolist() == [1.5, 2.0, 7.0]
    assert got.objective == pytest.approx(2.25 + 2 - 1.5)


def test_measurement_noise_is_reproducible_per_seed():
    def measurements(seed):
        m = Measure(Square(), ["a"], {}, {"u": "y0"}, "u", noise=0.05, seed=seed)
        return [m({"a": 1.0}).objective for _ in range(5)]

    assert measurements(1) == measurements(1)
    assert measurements(1) != measurements(2)
    assert np.std(measurements(1)) > 0


def test_measure_rejects_unknown_inputs():
    with pytest.raises(KeyError, match="nope"):
        Measure(Square(), ["nope"], {}, {"u": "y0"}, "u")


def _parse(*argv):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_cli_validates_arguments(capsys):
    args = _parse("recovery", "--runs", "3", "--steps", "4", "--workers", "1")
    assert (args.scenario, args.runs, args.steps, args.workers) == ("recovery", 3, 4, 1)
    assert _parse("gp-scaling", "--sizes", "10,20").sizes == (10, 20)
    for bad in (["recovery", "--runs", "0"], ["no-such-scenario"], ["gp-scaling", "--sizes", "10,x"]):
        with pytest.raises(SystemExit):
            _parse(*bad)
    err = capsys.readouterr().err
    assert "--runs" in err and "must be at least 1" in err and "--sizes" in err


def test_a_scenarios_further_comparisons_pair_runs_and_survive_a_replot(tmp_path):
    from dataclasses import replace

    from benchmarks.campaign.report import markdown_table, resummarise, summarise
    from benchmarks.campaign.scenarios import get_scenario

    recovery = get_scenario("recovery")
    raw, ablation = "worst prior, raw", "worst prior, raw, no prior-optimum starts"
    assert (ablation, raw) in recovery.comparisons
    assert recovery.arm(ablation).settings == {"prior_optimum_starts": False}
    scenario = replace(recovery, arms=(recovery.arm("constant prior"), recovery.arm(raw), recovery.arm(ablation)))
    # the ablation ends lower (better, minimizing) than its twin in runs 0-3 and higher in run 4
    ends = {"constant prior": [5.0] * 5, raw: [3.0, 3.0, 3.0, 3.0, 1.0], ablation: [2.0, 2.0, 2.0, 2.0, 2.5]}
    runs = [{"arm": arm, "run": i, "best": [9.0, end], "prior_r": [], "suggest_s": [0.1]}
            for arm, values in ends.items() for i, end in enumerate(values)]
    rows = summarise(scenario, runs, steps=1, accuracy={})
    versus = next(row for row in rows if row["arm"] == ablation)["vs"][raw]["1"]
    assert (versus["better"], versus["n"], versus["tied"]) == (4, 5, 0)
    table = markdown_table(scenario, rows, steps=1)
    assert f"| {ablation} | {raw} | 4/5 (0 tied)" in table

    stored = {"summary": [{"arm": raw, "r": 0.1, "r_std": 0.05, "mae": 6.0, "mae_std": 0.5}],
              "runs": runs, "config": {"steps": 1}}
    again = resummarise(scenario, stored)
    assert again[1]["r"] == 0.1 and again[2]["vs"][raw]["1"]["better"] == 4


def test_the_in_run_accuracy_is_the_median_of_each_runs_last_r_and_mae():
    from dataclasses import replace

    from benchmarks.campaign.report import markdown_table, summarise
    from benchmarks.campaign.scenarios import get_scenario

    recovery = get_scenario("recovery")
    raw = "worst prior, raw"
    scenario = replace(recovery, arms=(recovery.arm("constant prior"), recovery.arm(raw)))
    last = [(0.1, 2.0), (0.3, 1.0), (None, None), (0.5, 4.0)]  # (r, MAE) after the last step; None: undefined
    runs = [{"arm": raw, "run": i, "best": [9.0, 3.0], "prior_r": [0.9, r], "prior_mae": [0.1, m], "suggest_s": [0.1]}
            for i, (r, m) in enumerate(last)]
    runs += [{"arm": "constant prior", "run": i, "best": [9.0, 5.0], "prior_r": [], "suggest_s": [0.1]}
             for i in range(len(last))]
    rows = {row["arm"]: row for row in summarise(scenario, runs, steps=1, accuracy={})}
    assert (rows[raw]["in_run_r"], rows[raw]["in_run_mae"]) == (0.3, 2.0)
    assert rows["constant prior"]["in_run_r"] is None
    assert f"| {raw} | 4 | – | – | 0.3 / 2 |" in markdown_table(scenario, list(rows.values()), steps=1)
