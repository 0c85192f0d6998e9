"""The engine's speed-ups keep its behaviour: the prior's optima are searched once per prior and
projected into each step's box, and a suggest() under way can be cancelled, leaving the engine intact."""

import inspect
import threading
import time

import pytest
import torch

from service.cancel import Cancelled
from service.engine import Engine, Variable
from service.engine.acquisition import OptimizerSettings, _OnUnitCube
from tests.service.engine.conftest import FAST, Quadratic, box_problem

CENTRE = torch.tensor([0.8, -0.7, 0.6], dtype=torch.float64)


class Counting(Quadratic):
    def __init__(self, centre):
        super().__init__(centre)
        self.points = 0

    def forward(self, x):
        self.points += x.shape[:-1].numel()
        return super().forward(x)


def _engine(prior, max_travel: float | None = 0.3, **kw) -> Engine:
    problem = box_problem(3, max_travel=max_travel)
    engine = Engine(problem, prior=prior, settings=FAST, **kw)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        x = 0.4 * torch.rand(3, generator=g, dtype=torch.float64) - 0.2  # near the origin: the optimum is far
        engine.observe(problem.as_dict(x), float(Quadratic(CENTRE)(x)))
    return engine


def test_prior_optima_are_searched_once_per_prior_and_projected_into_the_box():
    prior = Counting(CENTRE)
    engine = _engine(prior)
    engine.suggest()
    first = prior.points
    optima = engine._prior_optima
    assert optima is not None and torch.allclose(optima[0], CENTRE, atol=1e-3)  # the best first
    engine.observe(engine.suggest(), 1.0)
    second = prior.points - first
    # the acquisition evaluates the prior too, but the search over FAST's 64 raw samples is not repeated
    assert second < first - FAST.optimizer.prior_raw_samples
    assert engine._prior_optima is optima
    engine.set_prior(Quadratic(-CENTRE))
    assert engine._prior_optima is None  # a new prior: searched again at the next suggest()


def test_projected_optimum_is_reached_at_the_box_edge():
    # The optimum lies beyond one max_travel: a perfect prior's suggestion goes to the box's edge toward it.
    engine = _engine(Quadratic(CENTRE), weight={"kind": "fixed", "w": 1.0})
    last = torch.tensor(list(engine.evaluations[-1][0].values()), dtype=torch.float64)
    x = torch.tensor(list(engine.suggest().values()), dtype=torch.float64)
    expected = torch.clamp(CENTRE, last - 0.3, last + 0.3)
    torch.testing.assert_close(x, expected, rtol=0, atol=0.02)


def test_cancel_stops_a_suggest_under_way_within_milliseconds_and_changes_nothing(monkeypatch):
    reference = _engine(Quadratic(CENTRE + 0.1))
    expected = reference.suggest()
    engine = _engine(Quadratic(CENTRE + 0.1))
    forward = _OnUnitCube.forward

    def slow(self, X):  # 50 ms per acquisition evaluation: a suggest() of seconds
        time.sleep(0.05)
        return forward(self, X)

    monkeypatch.setattr(_OnUnitCube, "forward", slow)
    abort = threading.Event()
    threading.Timer(0.1, abort.set).start()
    t0 = time.monotonic()
    with pytest.raises(Cancelled, match="interrupted while"):  # fitting or optimizing, whichever is under way
        engine.suggest(cancelled=abort.is_set)
    assert time.monotonic() - t0 < 0.1 + 0.3
    monkeypatch.setattr(_OnUnitCube, "forward", forward)
    assert engine.suggest() == expected  # as if the cancelled call had never happened


def test_cancel_during_the_fit_keeps_the_hyperparameters():
    engine = _engine(None)
    engine.suggest()
    before = engine.hyperparameters
    engine.observe({"x0": 0.5, "x1": 0.5, "x2": 0.5}, 3.0)
    with pytest.raises(Cancelled, match="fitting"):
        engine.suggest(cancelled=lambda: True)
    assert all(torch.equal(v, engine.hyperparameters[k]) for k, v in before.items())


def test_fixed_variables_with_the_projected_optima():
    problem = box_problem(2, max_travel=0.5)
    problem = problem.model_copy(update={"variables": [*problem.variables, Variable(name="h", low=0.2, high=0.2)]})
    engine = Engine(problem, prior=Quadratic(torch.tensor([0.9, -0.9, 0.2])), settings=FAST)
    engine.observe({"x0": 0.0, "x1": 0.0, "h": 0.2}, 1.6)
    x = engine.suggest()
    assert x["h"] == 0.2 and abs(x["x0"]) <= 0.5 + 1e-9 and abs(x["x1"]) <= 0.5 + 1e-9



def test_a_looser_acquisition_tolerance_stops_the_local_searches_sooner(monkeypatch):
    """OptimizerSettings.ftol reaches L-BFGS-B: the same step with ftol 1e-2 evaluates the acquisition
    less often than with scipy's default (measured on this toy: 6 against 12 evaluations)."""
    default = OptimizerSettings().ftol
    calls: list[float] = []
    original = _OnUnitCube.forward
    # each evaluation is labelled with the tolerance of the step under way
    monkeypatch.setattr(_OnUnitCube, "forward", lambda self, X: calls.append(ftol) or original(self, X))
    for ftol in (default, 1e-2):
        engine = _engine(None)
        optimizer = FAST.optimizer.model_copy(update={"ftol": ftol})
        engine.settings = FAST.model_copy(update={"optimizer": optimizer})
        engine.suggest()
    evaluations = {ftol: calls.count(ftol) for ftol in (default, 1e-2)}
    assert evaluations[1e-2] < evaluations[default]


class Ridge(Quadratic):
    """A quadratic bowl with a kink along x0 = x1, as |σx − σy| puts one in the injector's objective."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x) + 3 * (x[..., 0] - x[..., 1]).abs()


def test_shorter_line_searches_stop_bouncing_on_a_ridge(monkeypatch):
    """OptimizerSettings.maxls reaches L-BFGS-B, and on a kinked prior the default 8 spends far fewer
    acquisition evaluations than scipy's 20 (measured on this toy: 27 against 98)."""
    calls: list[int] = []
    original = _OnUnitCube.forward
    monkeypatch.setattr(_OnUnitCube, "forward", lambda self, X: calls.append(maxls) or original(self, X))
    default = OptimizerSettings().maxls
    for maxls in (20, default):
        engine = _engine(Ridge(CENTRE).float(), weight={"kind": "fixed", "w": 1.0})
        optimizer = FAST.optimizer.model_copy(update={"maxls": maxls})
        engine.settings = FAST.model_copy(update={"optimizer": optimizer})
        engine.suggest()
    assert calls.count(default) < calls.count(20) / 2


@pytest.mark.parametrize(
    ("dtype", "weight", "tolerance"),
    [(torch.float32, 1.0, "float32_prior_ftol"), (torch.float64, 1.0, "ftol"), (torch.float32, 0.0, "ftol")],
)
def test_a_float32_prior_in_the_mean_sets_the_acquisition_tolerance(monkeypatch, dtype, weight, tolerance):
    """While a float32 network carries weight, L-BFGS-B stops at its precision, not at scipy's default."""
    import service.engine.engine as engine_module

    seen: list[float | None] = []
    maximize = engine_module.maximize

    def recording(*args, **kwargs):
        seen.append(inspect.signature(maximize).bind(*args, **kwargs).arguments["settings"].ftol)
        return maximize(*args, **kwargs)

    monkeypatch.setattr(engine_module, "maximize", recording)
    engine = _engine(Quadratic(CENTRE).to(dtype), weight={"kind": "fixed", "w": weight})
    engine.suggest()
    assert seen == [getattr(FAST.optimizer, tolerance)]
    assert FAST.optimizer.float32_prior_ftol > FAST.optimizer.ftol
