"""The prior-mean contract: posterior → prior far from data, eval mode, no weight gradients, shapes, dtypes."""

import pytest
import torch
from botorch.sampling import SobolQMCNormalSampler
from torch import nn

from service.engine import Engine, PriorFunction, build_gp
from service.engine.prior import PriorMean
from tests.service.engine.conftest import FAST, box_problem


class Wavy(nn.Module):
    """A prior far from zero mean and unit scale, so a missing (un)standardization shows."""

    def forward(self, x):
        return 50.0 + 20.0 * torch.sin(x[..., 0] / 10.0) + x[..., 1] / 5.0


def _engine(direction: str, prior: nn.Module | None) -> Engine:
    problem = box_problem(2, low=0.0, high=100.0, direction=direction)
    engine = Engine(problem, prior=prior, settings=FAST)
    g = torch.Generator().manual_seed(0)
    for _ in range(6):
        x = 5.0 * torch.rand(2, generator=g, dtype=torch.float64)  # all data in one corner
        y = float(Wavy()(x)) + 7.0 + torch.rand(1, generator=g).item()  # the prior is off by ~7.5
        engine.observe(problem.as_dict(x), y)
    model = engine.model
    model.train()  # set hyperparameters so that "far" means many lengthscales, then predict
    model.covar_module.lengthscale = 0.02
    model.likelihood.noise = 1e-6
    model.eval()
    return engine


@pytest.mark.parametrize("direction", ["minimize", "maximize"])
def test_posterior_is_prior_far_away_and_data_nearby(direction):
    engine = _engine(direction, Wavy())
    far = torch.tensor([[90.0, 80.0], [60.0, 99.0], [40.0, 40.0]], dtype=torch.float64)
    mean, std = engine.predict(far)
    torch.testing.assert_close(mean, Wavy()(far), rtol=0, atol=1e-8)
    x_data = torch.stack([torch.tensor(list(x.values())) for x, _ in engine.evaluations]).double()
    y_data = torch.tensor([y for _, y in engine.evaluations], dtype=torch.float64)
    mean_at_data, std_at_data = engine.predict(x_data)
    torch.testing.assert_close(mean_at_data, y_data, rtol=0, atol=1e-3)
    assert std_at_data.max() < 0.01 * std.min()


def test_constant_prior_does_not_follow_the_nn_far_away():
    # The same check with the constant prior fails, so the test above measures the prior mean.
    mean, _ = _engine("minimize", None).predict(torch.tensor([[90.0, 80.0]], dtype=torch.float64))
    assert abs(float(mean[0]) - float(Wavy()(torch.tensor([90.0, 80.0])))) > 5.0


class DropoutNet(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.net = nn.Sequential(nn.Linear(2, 32), nn.ELU(), nn.Dropout(0.5), nn.Linear(32, 32), nn.ELU(),
                                 nn.Dropout(0.5), nn.Linear(32, 1)).double()

    def forward(self, x):
        return self.net(x / 100.0).squeeze(-1)


def test_dropout_prior_is_deterministic_during_and_after_the_fit():
    prior = DropoutNet()
    prior.train()  # left in training mode by its user: the engine must still see it in eval mode
    engine = _engine("minimize", prior)
    model = engine.model
    x = torch.rand(8, 2, dtype=torch.float64)  # normalized inputs, as the GP's mean receives them
    model.train()
    during = [model.mean_module(x) for _ in range(3)]
    model.eval()
    after = [model.mean_module(x) for _ in range(3)]
    for value in during + after:
        torch.testing.assert_close(value, during[0], rtol=0, atol=0)
    with torch.no_grad():
        expected = prior.eval()(100.0 * x)
    prior.train()
    torch.testing.assert_close(model.mean_module.standardized_prior(x), _standardize(model, expected))
    assert prior.training and all(m.training for m in prior.modules())  # its own mode given back
    p1, _ = engine.predict(100.0 * x)
    p2, _ = engine.predict(100.0 * x)
    torch.testing.assert_close(p1, p2, rtol=0, atol=0)


def _standardize(model, f):
    t = model.outcome_transform
    return (-f - t.means[..., 0]) / t.stdvs[..., 0]  # minimize: the GP models −f


def test_no_gradient_reaches_the_prior_weights():
    prior = DropoutNet()
    engine = _engine("minimize", prior)
    x = torch.rand(4, 1, 2, dtype=torch.float64, requires_grad=True)
    engine.model.posterior(x).mean.sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in prior.parameters())
    assert all(p.requires_grad for p in prior.parameters())  # and they were not switched off behind its back
    engine.observe({"x0": 50.0, "x1": 50.0}, 60.0)
    engine.suggest()  # a whole fit + acquisition
    assert all(p.grad is None for p in prior.parameters())


@pytest.mark.parametrize("shape", [(7,), (5, 1), (5, 3), (4, 2, 3), (2, 3, 4, 1)])
def test_mean_shapes(shape):
    problem = box_problem(2, low=0.0, high=100.0)
    prior = PriorFunction(Wavy(), problem)
    train_x = 100 * torch.rand(6, 2, dtype=torch.float64)
    model = build_gp(
        train_x,
        prior.maximand(train_x) + 1.0,
        torch.tensor(problem.free_bounds(), dtype=torch.float64),
        prior.maximand,
        weight=1.0,
    )
    x = torch.rand(*shape, 2, dtype=torch.float64)
    out = model.mean_module(x)
    assert out.shape == shape
    flat = model.mean_module(x.reshape(-1, 2)).reshape(shape)
    torch.testing.assert_close(out, flat, rtol=0, atol=1e-12)
    with torch.no_grad():
        posterior = model.posterior(100 * x)
    assert posterior.mean.shape == (*shape, 1)


def test_batched_model_uses_each_batch_standardization():
    problem = box_problem(2, low=0.0, high=100.0)
    prior = PriorFunction(Wavy(), problem)
    train_x = 5 * torch.rand(2, 6, 2, dtype=torch.float64)
    offsets = torch.tensor([[3.0], [300.0]], dtype=torch.float64)  # very different per-batch statistics
    train_y = prior.maximand(train_x) + offsets + torch.rand(2, 6, dtype=torch.float64)
    model = build_gp(
        train_x, train_y, torch.tensor(problem.free_bounds(), dtype=torch.float64), prior.maximand, weight=1.0
    )
    model.covar_module.lengthscale = 0.02
    model.eval()
    far = torch.tensor([[[90.0, 80.0]], [[70.0, 95.0]]], dtype=torch.float64)  # batch x q x d
    with torch.no_grad():
        mean = model.posterior(far).mean.squeeze(-1)
    torch.testing.assert_close(mean, prior.maximand(far), rtol=0, atol=1e-8)
    assert model.outcome_transform.means.shape == (2, 1, 1)


def test_fantasy_model_keeps_the_prior():
    engine = _engine("maximize", Wavy())
    x_new = torch.tensor([[[2.0, 2.0]], [[3.0, 1.0]]], dtype=torch.float64)  # 2 x 1 x d
    fantasy = engine.model.fantasize(x_new, SobolQMCNormalSampler(torch.Size([3]), seed=0))
    far = torch.tensor([[90.0, 80.0]], dtype=torch.float64)
    with torch.no_grad():
        mean = fantasy.posterior(far).mean
    assert mean.shape == (3, 2, 1, 1)
    torch.testing.assert_close(mean, Wavy()(far).expand(3, 2, 1).unsqueeze(-1), rtol=0, atol=1e-6)


def test_memo_of_training_inputs_changes_nothing_and_skips_them():
    problem = box_problem(2, low=0.0, high=100.0)
    seen = []

    class Counting(Wavy):
        def forward(self, x):
            seen.append(x.shape[:-1].numel())
            return super().forward(x)

    prior = PriorFunction(Counting(), problem)
    train_x = 100 * torch.rand(6, 2, dtype=torch.float64)
    model = build_gp(
        train_x,
        prior.maximand(train_x),
        torch.tensor(problem.free_bounds(), dtype=torch.float64),
        prior.maximand,
        weight=0.6,
    )
    model.eval()
    test = 100 * torch.rand(4, 1, 2, dtype=torch.float64)
    seen.clear()
    with torch.no_grad():
        model.posterior(test)
    assert seen == [4]  # the 4 test points only, not the 6 training points again
    fresh = PriorMean(prior.maximand, model.input_transform, model.outcome_transform, 0.6)
    fresh.raw_constant.data = model.mean_module.raw_constant.data
    full = torch.cat([model.train_inputs[0].expand(4, 6, 2), model.input_transform(test)], dim=-2)
    torch.testing.assert_close(model.mean_module(full), fresh(full), rtol=0, atol=0)


def test_float32_prior_is_cast():
    torch.manual_seed(0)
    net32 = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 1))
    net64 = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 1)).double()
    net64.load_state_dict({k: v.double() for k, v in net32.state_dict().items()})
    problem = box_problem(2, low=0.0, high=1.0)
    x = torch.rand(5, 2, dtype=torch.float64)
    y32, y64 = PriorFunction(net32, problem)(x), PriorFunction(net64, problem)(x)
    assert y32.dtype == torch.float64 and y32.shape == (5,)
    torch.testing.assert_close(y32, y64, rtol=1e-5, atol=1e-6)
    engine = Engine(problem, prior=net32, settings=FAST)
    engine.observe({"x0": 0.5, "x1": 0.5}, 1.0)
    assert set(engine.suggest()) == {"x0", "x1"}


def test_prior_output_shape_is_checked():
    problem = box_problem(2)
    with pytest.raises(ValueError, match="one objective value per point"):
        PriorFunction(nn.Linear(2, 3).double(), problem)(torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(TypeError, match="torch.nn.Module"):
        PriorFunction(lambda x: x.sum(-1), problem)
