"""Every suggestion lies inside bounds ∩ max-travel box, fixed variables held, across random problems."""

from __future__ import annotations

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.engine import UCB, Engine, LogEI, Objective, Problem, Variable
from tests.service.engine.conftest import FAST, Quadratic

unit = st.floats(0.0, 1.0)


@st.composite
def variables(draw, index: int) -> Variable:
    low = draw(st.floats(-100.0, 100.0))
    width = draw(st.floats(1e-3, 1e3))
    max_travel = draw(st.none() | st.floats(1e-3, 2.0).map(lambda f: f * width))
    if draw(st.booleans()):  # held fixed
        held = low + draw(unit) * width
        return Variable(name=f"v{index}", unit="A", low=held, high=held, max_travel=max_travel)
    return Variable(name=f"v{index}", unit="A", low=low, high=low + width, max_travel=max_travel)


@st.composite
def scenarios(draw):
    d = draw(st.integers(1, 4))
    vs = [draw(variables(i)) for i in range(d)]
    if all(v.fixed for v in vs):
        vs[0] = vs[0].model_copy(update={"high": vs[0].low + 1.0})
    problem = Problem(
        variables=vs, objective=Objective(name="f", direction=draw(st.sampled_from(["minimize", "maximize"])))
    )
    points = [[v.low + draw(unit) * (v.high - v.low) for v in vs]
              for _ in range(draw(st.integers(0, 4)))]
    values = [draw(st.floats(-10.0, 10.0)) for _ in points]
    current = None
    if draw(st.booleans()):  # the machine's own position, possibly outside the bounds but within a step
        current = {}
        for v in vs:
            reach = 0.99 * v.max_travel if v.max_travel is not None else 0.0
            current[v.name] = draw(st.floats(v.low - reach, v.high + reach))
    centre = torch.tensor([v.low + draw(unit) * (v.high - v.low) for v in vs], dtype=torch.float64)
    prior = draw(st.sampled_from([None, Quadratic(centre)]))
    acquisition = draw(st.sampled_from([LogEI(), UCB(beta=2.0)]))
    return problem, points, values, current, prior, acquisition


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_suggestion_inside_bounds_and_max_travel_box(scenario):
    problem, points, values, current, prior, acquisition = scenario
    engine = Engine(problem, prior=prior, acquisition=acquisition, settings=FAST)
    for x, y in zip(points, values):
        engine.observe(problem.as_dict(x), y)
    x = engine.suggest(current)
    anchor = current if current is not None else (problem.as_dict(points[-1]) if points else None)
    assert list(x) == problem.names
    for v in problem.variables:
        if v.fixed:
            assert x[v.name] == v.low
            continue
        assert v.low <= x[v.name] <= v.high
        if v.max_travel is not None and anchor is not None:
            assert abs(x[v.name] - anchor[v.name]) <= v.max_travel  # in floating point, as a guard checks it
