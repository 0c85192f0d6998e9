import math

import pytest
import torch

from service.expression import Expression, ExpressionError

LCLS = "sqrt(sx**2 + sy**2) + abs(sx - sy)"


def test_lcls_objective_on_floats():
    assert Expression(LCLS, ["sx", "sy"])({"sx": 3.0, "sy": 4.0}) == pytest.approx(6.0)


def test_tensor_evaluation_is_differentiable_and_matches_floats():
    sx = torch.tensor([0.3, 0.05], dtype=torch.float64, requires_grad=True)
    sy = torch.tensor([0.1, 0.05], dtype=torch.float64)
    f = Expression(LCLS, ["sx", "sy"])({"sx": sx, "sy": sy})
    expected = [math.hypot(0.3, 0.1) + 0.2, math.hypot(0.05, 0.05)]
    assert f.detach().tolist() == pytest.approx(expected)
    f.sum().backward()
    assert sx.grad is not None and torch.isfinite(sx.grad).all()


@pytest.mark.parametrize(
    "source, fragment",
    [
        ("__import__('os')", "not allowed"),
        ("sx.real", "not allowed"),
        ("sz + 1", "unknown name 'sz'"),
        ("sqrt(", "cannot parse"),
    ],
)
def test_refused_expressions_name_the_problem(source, fragment):
    with pytest.raises(ExpressionError, match=fragment):
        Expression(source, ["sx", "sy"])


def test_missing_value_is_named():
    with pytest.raises(ExpressionError, match="sy"):
        Expression(LCLS, ["sx", "sy"])({"sx": 1.0})
