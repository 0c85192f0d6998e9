"""The closed-form marginal likelihood agrees with GPyTorch's, value and gradient, and fits the same GP."""

import pytest
import torch
from botorch.models import SingleTaskGP
from botorch.optim.closures import get_loss_closure_with_grads
from botorch.optim.utils import get_parameters_and_bounds
from gpytorch.kernels import MaternKernel
from gpytorch.mlls import ExactMarginalLogLikelihood

from service.engine import likelihood
from service.engine.gp import FitSettings, build_gp, fit_gp, hyperparameters, load_hyperparameters

MEANS = ["constant", "fixed weight", "learned weight"]


def _problem(n: int, mean: str, seed: int = 0) -> SingleTaskGP:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 4, generator=g, dtype=torch.float64) * 2 - 1
    y = 5 * torch.sin(3 * x.sum(-1)) + 2 + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    bounds = torch.tensor([[-1.0] * 4, [1.0] * 4], dtype=torch.float64)
    if mean == "constant":
        return build_gp(x, y, bounds)
    prior = lambda z: 4 * torch.sin(3 * z.sum(-1))  # noqa: E731
    return build_gp(x, y, bounds, prior, weight=0.6, weight_spread=0.5 if mean == "learned weight" else None)


def _mll(model: SingleTaskGP) -> ExactMarginalLogLikelihood:
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.train()
    return mll


@pytest.mark.parametrize("mean", MEANS)
@pytest.mark.parametrize("n", [7, 60])
def test_value_and_gradient_agree_with_gpytorch(n: int, mean: str):
    mll = _mll(_problem(n, mean))
    assert likelihood.supports(mll)
    gp = mll.model
    with torch.no_grad():  # away from the initial values, where every term of the gradient is non-zero
        gp.covar_module.raw_lengthscale.copy_(torch.tensor([[0.3, 0.9, 1.7, 0.5]]))
        gp.likelihood.noise_covar.raw_noise.fill_(0.05)
        gp.mean_module.raw_constant.fill_(0.4)
    parameters, _ = get_parameters_and_bounds(mll, requires_grad=True)
    expected_value, expected_grads = get_loss_closure_with_grads(mll, parameters=parameters)()
    value, grads = likelihood.MarginalLikelihood(mll, parameters)()
    torch.testing.assert_close(value, expected_value, rtol=1e-12, atol=0)
    for g, e in zip(grads, expected_grads):
        assert e is not None and g.shape == e.shape
        torch.testing.assert_close(g, e, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mean", MEANS)
def test_a_fit_reaches_the_same_hyperparameters_as_through_gpytorch(mean: str, monkeypatch):
    model = _problem(40, mean, seed=3)
    start = hyperparameters(model)
    assert fit_gp(model, FitSettings(ftol=1e-12, maxiter=1000)).ok
    closed = hyperparameters(model)
    load_hyperparameters(model, start)
    monkeypatch.setattr(likelihood, "supports", lambda mll: False)
    assert fit_gp(model, FitSettings(ftol=1e-12, maxiter=1000)).ok
    for name, value in hyperparameters(model).items():
        torch.testing.assert_close(closed[name], value, rtol=1e-4, atol=1e-6)


def test_other_models_keep_gpytorch_likelihood():
    model = _problem(20, "constant")
    other = SingleTaskGP(model.train_inputs[0], model.train_targets.unsqueeze(-1), covar_module=MaternKernel())
    mll = _mll(other)
    assert not likelihood.supports(mll)
    with pytest.raises(TypeError, match="build_gp"):
        likelihood.MarginalLikelihood(mll, get_parameters_and_bounds(mll, requires_grad=True)[0])
    assert fit_gp(other, FitSettings()).ok
