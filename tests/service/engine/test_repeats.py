"""The re-proposal guard (RepeatSettings): a GP sure of its incumbent does not measure it again and again."""

from __future__ import annotations

import pytest
import torch

from service.engine import Engine, RepeatSettings
from tests.service.engine.test_optimization import F_MIN, HARTMANN, PROBLEM, RANGE, SETTINGS

STEPS = 12


def _run(repeats: RepeatSettings, seed: int = 0) -> list[list[float]]:
    """A perfect, noise-free prior from 3 random points: its runs find the optimum at once and stay there."""
    engine = Engine(PROBLEM, prior=HARTMANN, seed=seed, settings=SETTINGS.model_copy(update={"repeats": repeats}))
    g = torch.Generator().manual_seed(300 + seed)
    points = [torch.rand(6, generator=g, dtype=torch.float64).tolist() for _ in range(3)]
    for _ in range(3 + STEPS):
        x = points[len(engine.evaluations)] if len(engine.evaluations) < 3 else list(engine.suggest().values())
        engine.observe(PROBLEM.as_dict(x), float(HARTMANN(torch.tensor(x))))
    return [list(x.values()) for x, _ in engine.evaluations]


def _most_evaluations_of_one_setting(points: list[list[float]]) -> int:
    def same(a: list[float], b: list[float]) -> bool:
        return all(abs(p - q) <= v.setting_tolerance(p) for v, p, q in zip(PROBLEM.variables, a, b))

    return max(sum(same(p, q) for q in points) for p in points)


SEEDS = (0, 1, 2)


@pytest.mark.parametrize("seed", SEEDS)
def test_unguarded_the_perfect_prior_measures_its_optimum_again_and_again(seed):
    # measured: 8 of 15 evaluations at one setting on each seed; without that the tests below prove nothing
    assert _most_evaluations_of_one_setting(_run(RepeatSettings(most=1000), seed)) > 3


@pytest.mark.parametrize("seed", SEEDS)
def test_guarded_no_setting_is_measured_more_than_most_times_and_the_optimum_is_kept(seed):
    points = _run(RepeatSettings(), seed)
    # measured: 1, 2, 1 (seeds 0-2), however the evaluations are grouped: each counted around every one
    assert _most_evaluations_of_one_setting(points) <= RepeatSettings().most
    best = min(float(HARTMANN(torch.tensor(x))) for x in points)
    assert best - F_MIN <= 0.05 * RANGE  # measured: 2e-6, as unguarded


def test_noise_at_the_threshold_allows_repeats():
    # every fitted noise is >= 0: the guard stands aside and the run is the unguarded one, point for point
    assert _run(RepeatSettings(noise=0.0)) == _run(RepeatSettings(most=1000))
