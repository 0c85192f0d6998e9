"""Constraint models: bookkeeping, the constrained acquisitions' box, and what a good constraint prior buys."""

from __future__ import annotations

import math

import pytest
import torch

from service.engine import Engine
from service.problem import Constraint, Objective, Problem, Variable
from tests.service.engine.conftest import FAST, Quadratic

LIMIT = 0.5  # a + b must stay below it; the objective's own optimum (1, 1) lies outside


class Sum(torch.nn.Module):
    """g(x) = a + b: the constraint, and its perfect prior."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., 0] + x[..., 1]


def problem(max_travel: float | None = None, kind: str = "below") -> Problem:
    bound = {"below": LIMIT} if kind == "below" else {"above": -LIMIT}
    return Problem(
        variables=[Variable(name=n, low=-2.0, high=2.0, max_travel=max_travel) for n in ("a", "b")],
        objective=Objective(name="f"),
        constraints=[Constraint(name="g", pv="G", **bound)],
    )


def f(x: list[float]) -> float:
    return float((torch.tensor(x) - 1.0).pow(2).sum())


def observe_random(engine: Engine, seed: int, n: int = 3) -> list[list[float]]:
    gen = torch.Generator().manual_seed(seed)
    points = (torch.rand(n, 2, generator=gen, dtype=torch.float64) * 4 - 2).tolist()
    for x in points:
        engine.observe({"a": x[0], "b": x[1]}, f(x), {"g": x[0] + x[1]})
    return points


def test_best_seen_counts_only_feasible_points_and_each_constraint_has_its_own_quality():
    engine = Engine(problem(), prior=Quadratic(torch.ones(2)), constraint_priors={"g": Sum()},
                    constraint_weights={"g": {"kind": "correlation", "w0": 0.2}}, settings=FAST)
    assert engine.state.best_y is None and engine.state.n_feasible == 0
    engine.observe({"a": 1.0, "b": 1.0}, 0.0, {"g": 2.0})  # the best objective, infeasible
    assert engine.state.best_y is None and engine.state.constraints[0].n_violations == 1
    engine.observe({"a": 0.0, "b": 0.0}, 2.0, {"g": 0.0})
    engine.observe({"a": 0.2, "b": 0.2}, 1.28, {"g": 0.4})
    engine.observe({"a": 0.3, "b": 0.3}, 0.98, {"g": 0.7})  # the prior says 0.6
    st = engine.state
    assert (st.best_y, st.best_x, st.n_feasible) == (1.28, {"a": 0.2, "b": 0.2}, 2)
    (c,) = st.constraints
    assert (c.name, c.below, c.above, c.n_violations, c.last) == ("g", LIMIT, None, 2, 0.7)
    assert 0.99 < c.prior_r < 1.0 and c.prior_mae == pytest.approx(0.1 / 4)
    assert c.prior_w == pytest.approx(c.prior_r - 0.2)  # its own policy: r − w0
    assert st.prior_w == 1.0  # the objective's policy: fixed
    assert engine.feasible() == [False, True, True, False]


def test_observe_refuses_missing_unknown_or_non_finite_constraint_values_and_adds_nothing():
    engine = Engine(problem(), settings=FAST)
    with pytest.raises(ValueError, match=r"constraints: missing \['g'\]"):
        engine.observe({"a": 0.0, "b": 0.0}, 1.0)
    with pytest.raises(ValueError, match=r"constraints: unknown \['h'\]"):
        engine.observe({"a": 0.0, "b": 0.0}, 1.0, {"g": 0.0, "h": 1.0})
    with pytest.raises(ValueError, match="constraint g = nan is not finite"):
        engine.observe({"a": 0.0, "b": 0.0}, 1.0, {"g": math.nan})
    assert engine.state.n_observations == 0
    with pytest.raises(ValueError, match=r"constraint_priors: \['h'\] are not constraints"):
        Engine(problem(), constraint_priors={"h": Sum()})


@pytest.mark.parametrize("acquisition", [{"kind": "ei"}, {"kind": "ucb", "beta": 2.0}])
@pytest.mark.parametrize("kind", ["below", "above"])
def test_constrained_acquisition_never_leaves_bounds_and_travel_box(acquisition, kind):
    travel = 0.3
    for seed in range(6):
        engine = Engine(problem(travel, kind), prior=Quadratic(torch.ones(2)), acquisition=acquisition, seed=seed,
                        constraint_priors={"g": Sum()} if seed % 2 else None, settings=FAST)
        points = observe_random(engine, seed)
        current = {"a": points[-1][0], "b": points[-1][1]}
        x = engine.suggest(current)
        for name in ("a", "b"):
            assert -2.0 <= x[name] <= 2.0
            assert abs(x[name] - current[name]) <= travel


def first_suggestion_feasible(seed: int, constraint_prior: torch.nn.Module | None) -> bool:
    engine = Engine(problem(), prior=Quadratic(torch.ones(2)), seed=seed,
                    constraint_priors={"g": constraint_prior} if constraint_prior else None, settings=FAST)
    observe_random(engine, seed)
    x = engine.suggest()
    return x["a"] + x["b"] < LIMIT


def test_with_a_perfect_constraint_prior_the_first_suggestion_is_feasible():
    # Measured over these 12 seeds (3 random initial points each, EI, the FAST budgets): perfect prior
    # 12/12 feasible, constant constraint prior 4/12 (first 20 seeds: 20/20 and 6/20).
    seeds = range(12)
    perfect = sum(first_suggestion_feasible(s, Sum()) for s in seeds)
    constant = sum(first_suggestion_feasible(s, None) for s in seeds)
    assert perfect >= 11, perfect
    assert constant <= 8, constant  # the prior is what makes the difference


def feasible_proposals(seed: int, constrained: bool, steps: int = 6) -> int:
    """Of `steps` BO steps after 3 random points, how many proposals kept a + b below the limit (constant
    constraint prior); `constrained` False: the same objective with the constraint left out of the problem."""
    p = problem() if constrained else Problem(variables=problem().variables, objective=Objective(name="f"))
    engine = Engine(p, seed=seed, settings=FAST)
    gen = torch.Generator().manual_seed(seed)

    def tell(x: list[float]) -> None:
        engine.observe({"a": x[0], "b": x[1]}, f(x), {"g": x[0] + x[1]} if constrained else None)

    for x in (torch.rand(3, 2, generator=gen, dtype=torch.float64) * 4 - 2).tolist():
        tell(x)
    n = 0
    for _ in range(steps):
        s = engine.suggest()
        n += s["a"] + s["b"] < LIMIT
        tell([s["a"], s["b"]])
    return n


def test_the_constrained_engine_proposes_feasible_points_far_more_often_than_the_unconstrained_one():
    # Measured (6 steps each, EI, FAST): constrained 6, 4, 5, 3 feasible proposals on seeds 0-3, the
    # unconstrained engine 1, 1, 2, 0 (seeds 0-7: 39/48 against 10/48, constrained ahead on every seed).
    seeds = range(4)
    constrained = [feasible_proposals(s, True) for s in seeds]
    unconstrained = [feasible_proposals(s, False) for s in seeds]
    assert sum(constrained) >= 14 and sum(unconstrained) <= 8, (constrained, unconstrained)
    assert all(c > u for c, u in zip(constrained, unconstrained)), (constrained, unconstrained)
