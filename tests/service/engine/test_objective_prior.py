import pytest
import torch

from models.base import Channel, MachineModel
from service.engine import Engine, Objective, ObjectivePrior, Problem, Variable
from service.expression import ExpressionError


class TwoBeams(MachineModel):
    """sx = 2·q1 + q2 + charge, sy = q1 − q2 + 3·charge; charge defaults to 0.25."""

    def __init__(self):
        super().__init__(
            inputs=[
                Channel(name="q2", unit="T", low=-1, high=1, default=0.0),
                Channel(name="charge", unit="pC", low=0, high=1, default=0.25),
                Channel(name="q1", unit="T", low=-1, high=1, default=0.0),
            ],
            outputs=[
                Channel(name="OTR:XRMS", unit="um", low=0, high=10, default=1),
                Channel(name="OTR:YRMS", unit="um", low=0, high=10, default=1),
            ],
        )

    def forward(self, x):
        q2, charge, q1 = x.unbind(-1)
        return torch.stack([2 * q1 + q2 + charge, q1 - q2 + 3 * charge], dim=-1)


OBJECTIVE = "sqrt(sx**2 + sy**2) + abs(sx - sy)"
ALIASES = {"sx": "OTR:XRMS", "sy": "OTR:YRMS"}


def _expected(q1, q2, charge):
    sx, sy = 2 * q1 + q2 + charge, q1 - q2 + 3 * charge
    return (sx**2 + sy**2) ** 0.5 + abs(sx - sy)


def test_variables_constants_defaults_and_expression():
    prior = ObjectivePrior(TwoBeams(), ["q1", "q2"], {}, ALIASES, OBJECTIVE)
    x = torch.tensor([[0.3, -0.2], [0.9, 0.4]], dtype=torch.float64)  # (q1, q2), not the model's order
    expected = torch.tensor([_expected(0.3, -0.2, 0.25), _expected(0.9, 0.4, 0.25)], dtype=torch.float64)
    torch.testing.assert_close(prior(x), expected)
    with_charge = ObjectivePrior(TwoBeams(), ["q1", "q2"], {"charge": 0.7}, ALIASES, OBJECTIVE)
    assert float(with_charge(x[:1])) == pytest.approx(_expected(0.3, -0.2, 0.7))


def test_batch_shapes_and_gradient():
    prior = ObjectivePrior(TwoBeams(), ["q1", "q2"], {"charge": 0.5}, ALIASES, OBJECTIVE)
    x = torch.rand(4, 3, 2, dtype=torch.float64, requires_grad=True)
    y = prior(x)
    assert y.shape == (4, 3)
    y.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


@pytest.mark.parametrize(
    ("variables", "constants", "aliases", "expression", "message"),
    [
        (["q1", "q3"], {}, ALIASES, OBJECTIVE, r"variable names \['q3'\] are not model inputs"),
        (["q1"], {"gun": 1.0}, ALIASES, OBJECTIVE, r"constant names \['gun'\]"),
        (["q1"], {}, {"sx": "OTR:XRMS", "sy": "OTR:ZRMS"}, OBJECTIVE, r"alias target names \['OTR:ZRMS'\]"),
        (["q1", "q2"], {"q2": 0.1}, ALIASES, OBJECTIVE, r"\['q2'\] given both as variables and as constants"),
        (["q1"], {}, ALIASES, "sx + sz", "unknown name 'sz'"),
    ],
)
def test_configuration_errors(variables, constants, aliases, expression, message):
    with pytest.raises(ValueError, match=message):
        ObjectivePrior(TwoBeams(), variables, constants, aliases, expression)


def test_expression_errors_are_value_errors():
    assert issubclass(ExpressionError, ValueError)
    with pytest.raises(ValueError, match="expected 2 variables"):
        ObjectivePrior(TwoBeams(), ["q1", "q2"], {}, ALIASES, OBJECTIVE)(torch.zeros(3, dtype=torch.float64))


def test_as_engine_prior():
    problem = Problem(
        variables=[Variable(name="q1", low=-1, high=1), Variable(name="q2", low=0.1, high=0.1)],
        objective=Objective(name="f", direction="minimize"),
    )
    engine = Engine(problem, prior=ObjectivePrior(TwoBeams(), ["q1", "q2"], {}, ALIASES, OBJECTIVE))
    assert engine.prior_prediction({"q1": 0.5}) == pytest.approx(_expected(0.5, 0.1, 0.25))
