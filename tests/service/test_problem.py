import math

import pytest
from pydantic import ValidationError

from service.problem import Objective, Problem, Variable


def test_variable_validation_names_the_field():
    with pytest.raises(ValidationError, match="max_travel"):
        Variable(name="q1", low=0, high=1, max_travel=-0.1)
    with pytest.raises(ValidationError, match="low 1.0 > high 0.0"):
        Variable(name="q1", low=1, high=0)
    with pytest.raises(ValidationError, match="high"):
        Variable(name="q1", low=0, high=math.inf)
    with pytest.raises(ValidationError, match="direction"):
        Objective(name="f", direction="up")


def test_problem_rejects_duplicates_and_all_fixed():
    v = Variable(name="a", low=0, high=1)
    with pytest.raises(ValidationError, match="duplicate names"):
        Problem(variables=[v, v], objective=Objective(name="f", direction="minimize"))
    with pytest.raises(ValidationError, match="all are fixed"):
        Problem(variables=[Variable(name="a", low=0.5, high=0.5)], objective=Objective(name="f", direction="maximize"))


@pytest.fixture
def mixed() -> Problem:
    return Problem(
        variables=[
            Variable(name="a", low=0, high=1),
            Variable(name="b", low=2.0, high=2.0),
            Variable(name="c", low=10, high=20, max_travel=1),
        ],
        objective=Objective(name="f", direction="minimize"),
    )


def test_point_fills_fixed_and_orders(mixed):
    x = mixed.point({"c": 15, "a": 0.25})
    assert x == [0.25, 2.0, 15.0]
    assert mixed.free == [0, 2]
    assert mixed.as_dict(x) == {"a": 0.25, "b": 2.0, "c": 15.0}


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"a": 0.5}, "variable c is missing"),
        ({"a": 1.5, "c": 15}, r"a = 1.5 lies outside its bounds \[0.0, 1.0\]"),
        ({"a": math.nan, "c": 15}, "a = nan is not finite"),
        ({"a": "x", "c": 15}, "is not a number"),
        ({"a": 0.5, "c": 15, "d": 1}, r"unknown variables \['d'\]"),
        ({"a": 0.5, "b": 3.0, "c": 15}, "b is held fixed at 2.0; got 3.0"),
    ],
)
def test_point_errors(mixed, values, message):
    with pytest.raises(ValueError, match=message):
        mixed.point(values)


def test_anchor_ignores_fixed_and_allows_out_of_bounds(mixed):
    assert mixed.anchor({"a": 3.0, "b": -1.0, "c": 9.5}) == [3.0, 9.5]
