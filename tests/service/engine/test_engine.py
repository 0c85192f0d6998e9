"""Ask/tell behaviour: validation, state, rebuilding, fitting and its failures."""

import math

import numpy as np
import pytest
import scipy.stats
import torch
from structlog.testing import capture_logs

import service.engine.gp as gp_module
from service.engine import (
    UCB,
    CorrelationAdaptive,
    Engine,
    Objective,
    Problem,
    Variable,
    build_gp,
)
from tests.service.engine.conftest import FAST, Quadratic, box_problem

CENTRE = torch.tensor([0.3, -0.4, 0.1], dtype=torch.float64)


def _observed(engine: Engine, n: int, seed: int = 0) -> Engine:
    g = torch.Generator().manual_seed(seed)
    truth = Quadratic(CENTRE)
    for _ in range(n):
        x = 2 * torch.rand(3, generator=g, dtype=torch.float64) - 1
        engine.observe(engine.problem.as_dict(x), float(truth(x) + 0.1 * torch.sin(5 * x[0])))
    return engine


@pytest.mark.parametrize("y", [math.nan, math.inf, -math.inf, "1.0x", None, True])
def test_bad_objective_is_refused_and_nothing_added(problem3, y):
    engine = _observed(Engine(problem3, settings=FAST), 3)
    before = engine.state
    with pytest.raises(ValueError, match="objective f"):
        engine.observe({"x0": 0.0, "x1": 0.0, "x2": 0.0}, y)
    assert engine.state == before and len(engine.evaluations) == 3


def test_out_of_bounds_x_is_refused_and_nothing_added(problem3):
    engine = _observed(Engine(problem3, prior=Quadratic(CENTRE), settings=FAST), 3)
    before = engine.state
    with pytest.raises(ValueError, match=r"x1 = 1.5 lies outside its bounds"):
        engine.observe({"x0": 0.0, "x1": 1.5, "x2": 0.0}, 1.0)
    with pytest.raises(ValueError, match="x2 is missing"):
        engine.observe({"x0": 0.0, "x1": 0.5}, 1.0)
    assert engine.state == before


def test_state_holds_r_mae_and_w_after_every_observation(problem3):
    prior = Quadratic(CENTRE + 0.2)
    engine = Engine(problem3, prior=prior, weight=CorrelationAdaptive(w0=0.2, initial=0.9), settings=FAST)
    g = torch.Generator().manual_seed(1)
    m, y = [], []
    for n in range(1, 7):
        x = 2 * torch.rand(3, generator=g, dtype=torch.float64) - 1
        y.append(float(Quadratic(CENTRE)(x)))
        m.append(float(prior(x)))
        engine.observe(problem3.as_dict(x), y[-1])
        state = engine.state
        assert state.n_observations == state.step == n
        assert state.prior_mae == pytest.approx(np.mean(np.abs(np.array(y) - np.array(m))), abs=1e-12)
        if n < 3:
            assert state.prior_r is None and state.prior_w == 0.9
        else:
            r = scipy.stats.pearsonr(m, y).statistic
            assert state.prior_r == pytest.approx(r, abs=1e-12)
            assert state.prior_w == pytest.approx(min(1.0, max(0.0, r - 0.2)), abs=1e-12)
    assert state.best_y == min(y)


def test_constant_prior_state(problem3):
    state = _observed(Engine(problem3, settings=FAST), 4).state
    assert (state.prior_r, state.prior_mae, state.prior_w) == (None, None, 0.0)


def test_from_evaluations_with_same_hyperparameters_gives_the_same_posterior(problem3):
    original = _observed(Engine(problem3, prior=Quadratic(CENTRE + 0.1), settings=FAST), 5)
    original.suggest()
    _observed(original, 3, seed=7)
    original.suggest()  # fitted, warm-started, along the run's own path
    rebuilt = Engine.from_evaluations(
        problem3, original.evaluations, hyperparameters=original.hyperparameters,
        prior=Quadratic(CENTRE + 0.1), settings=FAST,
    )
    x = 2 * torch.rand(20, 3, dtype=torch.float64) - 1
    for a, b in zip(original.predict(x), rebuilt.predict(x)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    assert rebuilt.state.prior_w == original.state.prior_w and rebuilt.state.prior_r == original.state.prior_r
    refitted = Engine.from_evaluations(problem3, original.evaluations, prior=Quadratic(CENTRE + 0.1), settings=FAST)
    assert refitted.state.fit_ok and refitted.state.n_observations == 8


def test_warm_start_begins_where_the_last_fit_ended(problem3, monkeypatch):
    engine = _observed(Engine(problem3, settings=FAST), 5)
    engine.suggest()
    previous = engine.hyperparameters
    untrained = build_gp(
        torch.zeros(2, 3, dtype=torch.float64),
        torch.zeros(2, dtype=torch.float64),
        torch.tensor(problem3.free_bounds(), dtype=torch.float64),
    )
    assert not torch.equal(previous["covar_module.raw_lengthscale"], untrained.covar_module.raw_lengthscale)
    starts = []
    real_fit = gp_module.fit_gpytorch_mll_scipy

    def recording(mll, **kwargs):
        starts.append({k: p.detach().clone() for k, p in mll.model.named_parameters()})
        return real_fit(mll, **kwargs)

    monkeypatch.setattr(gp_module, "fit_gpytorch_mll_scipy", recording)
    _observed(engine, 1, seed=3)
    engine.suggest()
    for name, value in previous.items():
        torch.testing.assert_close(starts[0][name], value, rtol=0, atol=0)


def _counting_fits(monkeypatch) -> list[int]:
    """Each hyperparameter fit from now on appends its number of training points."""
    fits: list[int] = []
    real_fit = gp_module.fit_gpytorch_mll_scipy

    def counted(mll, **kwargs):
        fits.append(len(mll.model.train_targets))
        return real_fit(mll, **kwargs)

    monkeypatch.setattr(gp_module, "fit_gpytorch_mll_scipy", counted)
    return fits


LAGGED = FAST.model_copy(update={"lagged_fit_from": 1})  # the default lags from 100 evaluations on


def test_fitting_ahead_moves_the_fit_out_of_suggest_and_changes_no_suggestion(problem3, monkeypatch):
    truth = Quadratic(CENTRE)
    inline, ahead = (_observed(Engine(problem3, prior=truth, settings=LAGGED), 5) for _ in range(2))
    fits = _counting_fits(monkeypatch)
    # the first fit is on all five, each later one on all evaluations but the latest (at n = 6 that is five again)
    inline_fits = [[5], [], [6], [7]]
    for step in range(4):
        del fits[:]
        x = inline.suggest()
        assert fits == inline_fits[step]
        del fits[:]
        assert ahead.suggest() == x
        assert fits == ([5] if step == 0 else [])  # fitted ahead: nothing left to fit
        del fits[:]
        assert ahead.fit_ahead() and fits == ([] if step == 0 else [5 + step])
        assert ahead.state.fitted_on == 5 + step
        y = float(truth(torch.tensor(list(x.values()), dtype=torch.float64)))
        inline.observe(x, y)
        ahead.observe(x, y)
    assert inline.hyperparameters.keys() == ahead.hyperparameters.keys()


def test_without_the_lagged_fit_every_suggest_fits_on_every_evaluation(problem3, monkeypatch):
    engine = _observed(Engine(problem3, settings=FAST.model_copy(update={"lagged_fit_from": None})), 5)
    fits = _counting_fits(monkeypatch)
    engine.suggest()
    engine.fit_ahead()  # already fitted on all five: nothing to do
    _observed(engine, 1, seed=3)
    engine.suggest()
    assert fits == [5, 6]


def test_the_fit_lags_from_lagged_fit_from_evaluations_on(problem3, monkeypatch):
    engine = _observed(Engine(problem3, settings=FAST.model_copy(update={"lagged_fit_from": 7})), 5)
    fits = _counting_fits(monkeypatch)
    for seed in range(4):  # suggest at n = 5, 6, 7, 8
        engine.suggest()
        _observed(engine, 1, seed=10 + seed)
    assert fits == [5, 6, 7]  # at n = 7 the fit on 6 is there already; at n = 8 it is on 7


@pytest.mark.parametrize("w, lag_from, fitted_on", [(1.0, 6, [5, 5, 6]), (1.0, 7, [5, 6, 6]), (0.0, 6, [5, 6, 7]),
                                                  (1.0, None, [5, 6, 7])])
def test_the_fit_lags_while_the_prior_carries_weight(problem3, monkeypatch, w, lag_from, fitted_on):
    settings = FAST.model_copy(update={"lagged_fit_with_prior_from": lag_from})
    prior, weight = Quadratic(CENTRE), {"kind": "fixed", "w": w}
    engine = _observed(Engine(problem3, prior=prior, weight=weight, settings=settings), 5)
    fits = _counting_fits(monkeypatch)
    for seed in range(3):  # suggest at n = 5, 6, 7
        engine.suggest()
        assert engine.state.fitted_on == fitted_on[seed]
        _observed(engine, 1, seed=10 + seed)
    assert fits == sorted(set(fitted_on))


def test_a_cancelled_fit_ahead_adopts_nothing(problem3):
    engine, twin = (_observed(Engine(problem3, settings=LAGGED), 5) for _ in range(2))
    for e in (engine, twin):
        e.suggest()
        _observed(e, 1, seed=4)
        e.suggest()
    before = engine.hyperparameters
    assert not engine.fit_ahead(cancelled=lambda: True)
    assert engine.state.fitted_on == 5 and all(torch.equal(v, engine.hyperparameters[k]) for k, v in before.items())
    for e in (engine, twin):
        _observed(e, 1, seed=5)
    assert engine.suggest() == twin.suggest()  # the fit it gave up is made inline, from the same start
    assert engine.state.fitted_on == twin.state.fitted_on == 6


def test_failed_fit_falls_back_to_the_last_good_hyperparameters(problem3, monkeypatch):
    engine = _observed(Engine(problem3, settings=FAST), 5)
    engine.suggest()
    good = engine.hyperparameters
    assert engine.state.fit_ok

    def failing(mll, **kwargs):
        with torch.no_grad():
            for p in mll.model.parameters():
                p.add_(3.0)  # a fit that wrecks the parameters on its way down
        raise RuntimeError("cholesky failed")

    monkeypatch.setattr(gp_module, "fit_gpytorch_mll_scipy", failing)
    _observed(engine, 1, seed=5)
    with capture_logs() as logs:
        x = engine.suggest()
    state = engine.state
    assert not state.fit_ok
    assert "cholesky failed" in state.fit_message and "kept the previous step's hyperparameters" in state.fit_message
    assert any(e["event"] == "fit failed" and e["log_level"] == "warning" for e in logs)
    for name, p in engine.model.named_parameters():
        torch.testing.assert_close(p.detach(), good[name], rtol=0, atol=0)
    assert engine.hyperparameters.keys() == good.keys()
    problem3.point(x)  # still a valid suggestion


def test_failed_first_fit_says_so(problem3, monkeypatch):
    monkeypatch.setattr(gp_module, "fit_gpytorch_mll_scipy", lambda mll, **kw: (_ for _ in ()).throw(ValueError("nan")))
    engine = _observed(Engine(problem3, settings=FAST), 3)
    engine.suggest()
    assert not engine.state.fit_ok and "initial hyperparameters" in engine.state.fit_message
    assert engine.hyperparameters is None


def test_timings_are_recorded(problem3):
    engine = _observed(Engine(problem3, prior=Quadratic(CENTRE), settings=FAST), 4)
    engine.suggest()
    state = engine.state
    assert state.fit_s > 0 and state.acq_s > 0 and state.fit_ok and "iterations" in state.fit_message


def test_set_prior_recomputes_quality(problem3):
    engine = _observed(Engine(problem3, prior=Quadratic(CENTRE), settings=FAST), 6)
    good = engine.state.prior_r
    engine.set_prior(Quadratic(-CENTRE))
    worse = engine.state.prior_r
    assert good > 0.9 and worse < good
    m = [float(Quadratic(-CENTRE)(torch.tensor(list(x.values()), dtype=torch.float64))) for x, _ in engine.evaluations]
    assert worse == pytest.approx(scipy.stats.pearsonr(m, [y for _, y in engine.evaluations]).statistic, abs=1e-12)
    engine.set_prior(None)
    assert engine.state.prior_r is None and engine.state.prior_w == 0.0 and engine.prior is None
    assert engine.prior_prediction({"x0": 0, "x1": 0, "x2": 0}) is None


def test_prior_prediction_checks_bounds(problem3):
    engine = Engine(problem3, prior=Quadratic(CENTRE))
    assert engine.prior_prediction({"x0": 0.3, "x1": -0.4, "x2": 0.1}) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="outside its bounds"):
        engine.prior_prediction({"x0": 3, "x1": 0, "x2": 0})


def test_first_suggestion_without_data(problem3):
    # With a prior the posterior is the prior, so its optimum; without one, a seeded random point.
    x = Engine(problem3, prior=Quadratic(CENTRE), settings=FAST).suggest()
    assert list(x.values()) == pytest.approx(CENTRE.tolist(), abs=1e-4)
    a, b, c = (Engine(problem3, seed=s, settings=FAST).suggest() for s in (4, 4, 5))
    assert a == b and a != c
    problem3.point(a)


def test_suggestions_depend_on_the_seed_only(problem3):
    a, b = (_observed(Engine(problem3, prior=Quadratic(CENTRE + 0.3), seed=9, settings=FAST), 4) for _ in range(2))
    torch.manual_seed(1)
    first = a.suggest()
    torch.manual_seed(2)
    state = torch.random.get_rng_state()
    assert b.suggest() == first
    assert torch.equal(torch.random.get_rng_state(), state)  # and the caller's random stream is untouched


def test_suggest_runs_on_its_own_thread_count(problem3):
    engine = _observed(Engine(problem3, settings=FAST.model_copy(update={"threads": 1})), 3)
    seen = []
    engine._maximize = lambda *args: seen.append(torch.get_num_threads()) or torch.zeros(3, dtype=torch.float64)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        engine.suggest()
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_fixed_variables_are_held_and_not_optimized():
    problem = Problem(
        variables=[
            Variable(name="a", low=-1, high=1),
            Variable(name="b", low=0.7, high=0.7),
            Variable(name="c", low=-1, high=1),
        ],
        objective=Objective(name="f", direction="maximize"),
    )
    engine = Engine(problem, prior=Quadratic(torch.tensor([0.0, 0.0, 0.0])), acquisition=UCB(beta=2.0), settings=FAST)
    engine.observe({"a": 0.1, "b": 0.7, "c": 0.2}, 1.0)
    engine.observe({"a": -0.5, "c": 0.4}, 2.0)
    x = engine.suggest()
    assert x["b"] == 0.7
    assert engine.model.train_inputs[0].shape[-1] == 2  # the GP does not see b
    assert engine.prior_prediction({"a": 1.0, "c": 1.0}) == pytest.approx(1.0 + 0.49 + 1.0)


def test_current_too_far_outside_the_bounds():
    engine = Engine(box_problem(2, max_travel=0.1), settings=FAST)
    with pytest.raises(ValueError, match="x1 = 1.5 is more than its max_travel 0.1 outside"):
        engine.suggest({"x0": 0.0, "x1": 1.5})
    x = engine.suggest({"x0": 0.0, "x1": 1.05})  # out of bounds, but within a step of them
    assert 0.95 <= x["x1"] <= 1.0


def test_config_dicts_are_validated():
    engine = Engine(
        box_problem(2).model_dump(), weight={"kind": "linear", "n_steps": 5}, acquisition={"kind": "ucb", "beta": 4}
    )
    assert engine.acquisition == UCB(beta=4.0)
    with pytest.raises(ValueError, match="beta"):
        Engine(box_problem(2), acquisition={"kind": "ucb", "beta": -1})
