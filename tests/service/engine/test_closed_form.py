"""ClosedFormGP gives the acquisition the same posterior as SingleTaskGP.posterior, with and without a prior."""

import pytest
import torch
from botorch.acquisition import analytic

from service.engine import Engine, PriorFunction, build_gp
from service.engine.closed_form import ClosedFormGP, supports
from tests.service.engine.conftest import FAST, Quadratic, box_problem


def _gp(n: int, prior: bool, seed: int = 0):
    problem = box_problem(3, low=-2.0, high=3.0)
    g = torch.Generator().manual_seed(seed)
    x = -2.0 + 5.0 * torch.rand(n, 3, generator=g, dtype=torch.float64)
    y = (x - 0.5).pow(2).sum(-1) + 0.3 * torch.sin(4 * x[:, 0])
    module = Quadratic(torch.tensor([0.4, 0.6, 0.5])) if prior else None
    engine = Engine.from_evaluations(
        problem, [(problem.as_dict(xi), float(yi)) for xi, yi in zip(x, y)], prior=module, settings=FAST
    )
    return engine.model


@pytest.mark.parametrize("prior", [False, True])
@pytest.mark.parametrize("n", [1, 6, 60])
def test_posterior_matches_gpytorch(n, prior):
    gp = _gp(n, prior)
    x = -2.0 + 5.0 * torch.rand(7, 1, 3, dtype=torch.float64)
    x = torch.cat([x, gp.train_inputs[0][:2].unsqueeze(-2) * 5.0 - 2.0])  # at training points too
    with torch.no_grad():
        expected, got = gp.posterior(x), ClosedFormGP(gp).posterior(x)
    torch.testing.assert_close(got.mean, expected.mean, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(got.variance, expected.variance, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("prior", [False, True])
@pytest.mark.parametrize("n", [1, 6, 60])
def test_gradients_of_mean_and_variance_match_gpytorch(n, prior):
    gp = _gp(n, prior, seed=1)
    x = -2.0 + 5.0 * torch.rand(9, 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    x[0, 0] = gp.train_inputs[0][0] * 5.0 - 2.0  # at a training point
    for moment in ("mean", "variance"):
        grads = []
        for model in (gp, ClosedFormGP(gp)):
            xi = x.clone().requires_grad_(True)
            (g,) = torch.autograd.grad(getattr(model.posterior(xi), moment).sum(), xi)
            grads.append(g)
        if (n, moment) != (1, "mean"):  # one standardized observation leaves nothing for the mean to follow
            assert grads[0].abs().max() > 0
        torch.testing.assert_close(grads[1], grads[0], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kind", ["ei", "ucb"])
def test_acquisition_values_and_gradients_match(kind):
    gp = _gp(20, prior=True)
    build = {
        "ei": lambda m: analytic.LogExpectedImprovement(m, best_f=float(gp.train_targets.max())),
        "ucb": lambda m: analytic.UpperConfidenceBound(m, beta=2.0),
    }[kind]
    x = (-2.0 + 5.0 * torch.rand(5, 1, 3, dtype=torch.float64)).requires_grad_(True)
    expected = build(gp)(x)
    (grad_expected,) = torch.autograd.grad(expected.sum(), x)
    got = build(ClosedFormGP(gp))(x)
    (grad_got,) = torch.autograd.grad(got.sum(), x)
    torch.testing.assert_close(got, expected, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(grad_got, grad_expected, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("prior", [False, True])
def test_it_holds_no_modules_for_an_acquisitions_per_call_move_to_walk(prior):
    model = ClosedFormGP(_gp(5, prior))
    assert list(model.children()) == [] and list(model.parameters()) == []


def test_only_the_gps_it_covers():
    gp = _gp(5, prior=False)
    assert supports(gp)
    gp.train()
    with pytest.raises(TypeError, match="eval-mode"):
        ClosedFormGP(gp)
    problem = box_problem(2)
    prior = PriorFunction(Quadratic(torch.zeros(2)), problem)
    batched = build_gp(torch.rand(2, 4, 2, dtype=torch.float64), torch.rand(2, 4, dtype=torch.float64),
                       torch.tensor(problem.free_bounds(), dtype=torch.float64), prior.maximand, 1.0)
    assert not supports(batched)
