import numpy as np
import pytest
import scipy.stats
import torch
from pydantic import TypeAdapter, ValidationError

from service.engine import (
    CorrelationAdaptive,
    Engine,
    FixedWeight,
    LearnedWeight,
    LinearFlattening,
    PriorQuality,
    WeightPolicy,
)
from service.engine.prior import PriorMean
from tests.service.engine.conftest import FAST, Quadratic, box_problem


def test_linear_flattening_formula():
    policy = LinearFlattening(n_steps=10)
    weights = [policy.weight(PriorQuality(step=s, r=None, mae=None)) for s in range(13)]
    assert weights == [max(0.0, 1 - s / 10) for s in range(13)]
    assert weights[0] == 1.0 and weights[5] == 0.5 and weights[10] == 0.0 and weights[12] == 0.0


@pytest.mark.parametrize(
    ("r", "w0", "initial", "expected"),
    [(None, 0.2, 0.7, 0.7), (0.9, 0.2, 1.0, 0.7), (0.1, 0.2, 1.0, 0.0), (-0.8, 0.2, 1.0, 0.0), (1.0, 0.0, 0.3, 1.0)],
)
def test_correlation_adaptive_formula(r, w0, initial, expected):
    w = CorrelationAdaptive(w0=w0, initial=initial).weight(PriorQuality(step=5, r=r, mae=0.1))
    assert w == pytest.approx(expected, abs=1e-15)


def test_fixed_weight_and_union_parsing():
    assert FixedWeight(w=0.3).weight(PriorQuality(step=99, r=-1.0, mae=5.0)) == 0.3
    adapter = TypeAdapter(WeightPolicy)
    assert adapter.validate_python({"kind": "linear", "n_steps": 4}) == LinearFlattening(n_steps=4)
    assert adapter.validate_python({"kind": "correlation"}) == CorrelationAdaptive(w0=0.2, initial=1.0)
    with pytest.raises(ValidationError, match="n_steps"):
        adapter.validate_python({"kind": "linear", "n_steps": 0})
    with pytest.raises(ValidationError, match="kind"):
        adapter.validate_python({"kind": "cosine"})


def test_r_and_mae_match_scipy_and_numpy():
    rng = np.random.default_rng(3)
    m = rng.normal(size=17)
    y = 0.6 * m + rng.normal(scale=0.5, size=17)
    q = PriorQuality.of(m.tolist(), y.tolist())
    assert q.step == 17
    assert q.r == pytest.approx(scipy.stats.pearsonr(m, y).statistic, abs=1e-12)
    assert q.mae == pytest.approx(np.mean(np.abs(y - m)), abs=1e-12)
    assert PriorQuality.of((-m).tolist(), y.tolist()).r == pytest.approx(-q.r, abs=1e-12)


def test_r_undefined_before_three_points_or_without_variance():
    assert PriorQuality.of([1.0, 2.0], [1.0, 3.0]).r is None
    assert PriorQuality.of([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]).r is None
    assert PriorQuality.of([1.0, 2.0, 3.0], [5.0, 5.0, 5.0]).r is None
    assert PriorQuality.of([1.0, 2.0, 3.0], [1.0, 2.0, 4.0]).r is not None
    assert PriorQuality.of([], []).mae is None


def _learned_w(prior: torch.nn.Module, n: int = 15) -> float:
    """The learned weight after n random evaluations of the quadratic bowl centred at 0.3 (2-D)."""
    truth = Quadratic(torch.tensor([0.3, -0.2]))
    engine = Engine(box_problem(2), prior=prior, weight=LearnedWeight(), settings=FAST)
    g = torch.Generator().manual_seed(3)
    for x in 2 * torch.rand(n, 2, generator=g, dtype=torch.float64) - 1:
        engine.observe(engine.problem.as_dict(x), float(truth(x)))
    engine.suggest()  # the fit that sets w
    return engine.state.prior_w


class _Shifted(torch.nn.Module):
    """The bowl with its optimum in the wrong corner: a prior of the right scale and the wrong shape."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 4.0 - Quadratic(torch.tensor([-0.9, 0.9]))(x)


def test_the_learned_weight_stays_in_bounds_trusts_a_true_prior_and_lowers_a_misleading_one():
    exact, misleading = _learned_w(Quadratic(torch.tensor([0.3, -0.2]))), _learned_w(_Shifted())
    assert 0.0 <= misleading <= 1.0 and 0.0 <= exact <= 1.0
    assert exact > 0.9  # measured: 1.0 and 0.035
    assert misleading < exact - 0.2


class _Inverted(torch.nn.Module):
    """The bowl upside down: a prior anti-correlated with the truth (r = −1 on any points)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return -Quadratic(torch.tensor([0.3, -0.2]))(x)


def _observed(weight: LearnedWeight | None, prior: torch.nn.Module | None, n: int = 10) -> Engine:
    truth = Quadratic(torch.tensor([0.3, -0.2]))
    engine = Engine(box_problem(2), prior=prior, weight=weight or LearnedWeight(), settings=FAST)
    g = torch.Generator().manual_seed(5)
    for x in 2 * torch.rand(n, 2, generator=g, dtype=torch.float64) - 1:
        engine.observe(engine.problem.as_dict(x), float(truth(x)))
    return engine


def test_the_learned_weight_drops_an_anti_correlated_prior_to_the_constant_prior():
    assert LearnedWeight().dropped(PriorQuality(step=10, r=0.0, mae=1.0))
    assert not LearnedWeight().dropped(PriorQuality(step=10, r=0.01, mae=1.0))
    assert not LearnedWeight().dropped(PriorQuality(step=9, r=-1.0, mae=1.0))  # too few points to judge
    assert LearnedWeight(drop_from=3).dropped(PriorQuality(step=3, r=-0.5, mae=1.0))
    assert not LearnedWeight(drop_at=None).dropped(PriorQuality(step=20, r=-1.0, mae=1.0))

    kept = _observed(LearnedWeight(drop_at=None), _Inverted())
    kept.suggest()
    assert kept.state.prior_r == pytest.approx(-1.0) and isinstance(kept.model.mean_module, PriorMean)

    dropped, constant = _observed(None, _Inverted()), _observed(None, None)
    x_dropped, x_constant = dropped.suggest(), constant.suggest()
    assert dropped.state.prior_w == 0.0 and not isinstance(dropped.model.mean_module, PriorMean)
    assert x_dropped == x_constant  # the constant prior's GP and search, to the digit
