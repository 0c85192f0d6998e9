"""Optimization performance on Hartmann-6 (analytic, 6-D, min −3.32237), median over fixed seeds.

Each seed starts all priors from the same single random point, as the AMIS study starts from one.
The margins were measured with exactly this code and are written beside each assert. The runs are
deterministic (seeded engine, one torch thread), so the numbers repeat on the same software.
"""

from __future__ import annotations

import math
import statistics
from functools import cache

import torch
from botorch.test_functions import Hartmann

from service.engine import (
    CorrelationAdaptive,
    Engine,
    EngineSettings,
    FitSettings,
    FixedWeight,
    Objective,
    OptimizerSettings,
    Problem,
    Variable,
)

HARTMANN = Hartmann(dim=6)
F_MIN, F_MAX = -3.32237, 0.0  # Hartmann-6 lies in (−3.32237, 0]: its range is 3.32237
RANGE = F_MAX - F_MIN
PROBLEM = Problem(
    variables=[Variable(name=f"x{i}", unit="", low=0.0, high=1.0) for i in range(6)],
    objective=Objective(name="f", direction="minimize"),
)
# Explicit budgets (not the defaults), so that the measured numbers below stay tied to this code.
SETTINGS = EngineSettings(
    fit=FitSettings(maxiter=100, ftol=1e-6),
    optimizer=OptimizerSettings(raw_samples=64, num_restarts=2, prior_raw_samples=512, prior_restarts=4, maxiter=50),
)
SEEDS = (0, 1, 2, 3, 4)
STEPS = 10
NEAR = 0.1 * RANGE  # "reached the optimum": within 10 % of the objective's range
LEVEL = -0.75  # "got somewhere": 23 % of the way from the plateau at 0 down to the optimum


class Distorted(torch.nn.Module):
    """scale · H(x + shift) + offset: a prior with the optimum moved, the scale and offset wrong."""

    def __init__(self, shift: float, scale: float, offset: float):
        super().__init__()
        self.shift, self.scale, self.offset = shift, scale, offset

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * HARTMANN((x + self.shift).clamp(0.0, 1.0)) + self.offset


PRIORS = {
    "constant": (None, FixedWeight()),
    "accurate": (Distorted(0.05, 1.5, 0.5), FixedWeight()),  # r ≈ 0.9 over the first evaluations
    "anti": (Distorted(0.0, -1.0, 0.0), CorrelationAdaptive(w0=0.2, initial=1.0)),  # r = −1
}


def _evaluate(engine: Engine, x: dict[str, float]) -> None:
    engine.observe(x, float(HARTMANN(torch.tensor(list(x.values()), dtype=torch.float64))))


@cache
def best_so_far(name: str, seed: int, stop_at: float = -math.inf) -> tuple[float, ...]:
    """Best value after each BO step, for at most STEPS steps or until it is ≤ `stop_at`."""
    prior, weight = PRIORS[name]
    engine = Engine(PROBLEM, prior=prior, weight=weight, seed=seed, settings=SETTINGS)
    start = torch.rand(6, generator=torch.Generator().manual_seed(100 + seed), dtype=torch.float64)
    _evaluate(engine, PROBLEM.as_dict(start))
    best: list[float] = []
    while len(best) < STEPS and not (best and best[-1] <= stop_at):
        _evaluate(engine, engine.suggest())
        best.append(engine.state.best_y)
    return tuple(best)


def steps_to(level: float, best: tuple[float, ...]) -> int:
    """BO steps until the best value is ≤ level; STEPS + 1 if not within STEPS."""
    return next((i + 1 for i, b in enumerate(best) if b <= level), STEPS + 1)


def median_steps(name: str, level: float) -> float:
    stop = level if name != "constant" else -math.inf  # the constant prior's full runs serve both tests
    return statistics.median(steps_to(level, best_so_far(name, s, stop)) for s in SEEDS)


def test_perfect_prior_reaches_the_optimum_in_one_step():
    for seed in SEEDS[:3]:
        engine = Engine(PROBLEM, prior=HARTMANN, seed=seed, settings=SETTINGS)
        g = torch.Generator().manual_seed(200 + seed)
        for _ in range(3):
            _evaluate(engine, PROBLEM.as_dict(torch.rand(6, generator=g, dtype=torch.float64)))
        _evaluate(engine, engine.suggest())
        regret = engine.evaluations[-1][1] - F_MIN
        # measured: regret 2.0e-6 for seeds 0-5, against a 5 % bar of 0.166
        assert regret <= 0.05 * RANGE, f"seed {seed}: first suggestion {regret:.3f} above the optimum"


def test_accurate_prior_reaches_the_optimum_in_fewer_steps():
    # measured, steps to within 10 % of the range: accurate 1, 1, 1, 6, 1 (median 1); the constant
    # prior not within 10 steps (11) on any of the 5 seeds; on 10 seeds the medians are 1 and 11 too
    assert median_steps("accurate", F_MIN + NEAR) < median_steps("constant", F_MIN + NEAR)


def test_anti_correlated_prior_with_correlation_policy_is_not_much_worse():
    # Until r is defined (3 points) the policy trusts the prior fully, so the anti prior costs its
    # first two steps; then r = -1 and w = 0. Measured, steps to f <= -0.75: constant 7, 7, 1, 11, 10
    # (median 7), anti 11, 3, 1, 11, 5 (median 5); on 10 seeds 5.5 and 6. The same prior at a fixed
    # w = 1 stays stuck (11 on 9 of 10 seeds, median 11): the margin of 2 steps separates the two.
    assert median_steps("anti", LEVEL) <= median_steps("constant", LEVEL) + 2
