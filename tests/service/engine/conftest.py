"""Shared set-up of the engine tests: one torch thread (the box is shared), small analytic problems."""

from __future__ import annotations

import pytest
import torch

from service.engine import EngineSettings, Objective, OptimizerSettings, Problem, Variable

torch.set_num_threads(1)

# Smaller budgets than the defaults, to keep the suite fast; the statistical tests use the defaults.
FAST = EngineSettings(optimizer=OptimizerSettings(raw_samples=32, num_restarts=2, prior_raw_samples=64, maxiter=30))


def box_problem(d: int, low: float = -1.0, high: float = 1.0, direction: str = "minimize", **kw) -> Problem:
    return Problem(
        variables=[Variable(name=f"x{i}", unit="mm", low=low, high=high, **kw) for i in range(d)],
        objective=Objective(name="f", direction=direction),
    )


class Quadratic(torch.nn.Module):
    """f(x) = |x − centre|², a prior and a test objective with a known optimum."""

    def __init__(self, centre: torch.Tensor):
        super().__init__()
        self.register_buffer("centre", torch.as_tensor(centre, dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.centre).pow(2).sum(-1)


@pytest.fixture
def problem3() -> Problem:
    return box_problem(3)
