"""GP prediction time against the size of the historical data set (the paper's Fig. 'evaluation times').

Two ways to use n historical points: put them all into the GP (exact GP; its first prediction solves
an n × n system, O(n³)), or let the NN surrogate carry them and give the GP only the run's own few
points with the NN as prior mean (cost independent of n). Times are for the posterior mean and
variance on 100 test points, from a fresh model (cold caches), single-threaded, exact Cholesky; they
are normalised by the NN's own inference time on the same 100 points. GP hyperparameters are fixed
(they do not change the cost of a prediction), so no fitting time is counted.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

N_TEST = 100
N_LOCAL = 10  # the run's own points, given to the GP that has the NN prior


def _timed(fn: Callable[[], Any], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _prior_mean(f: Callable[[torch.Tensor], torch.Tensor], lo: torch.Tensor, hi: torch.Tensor, mu: float,
                sd: float):
    """A gpytorch mean from a callable in physical units, for GP inputs in the unit cube."""
    import gpytorch

    class PriorMean(gpytorch.means.Mean):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return (f(lo + x * (hi - lo)) - mu) / sd

    return PriorMean()


def _gp(x: torch.Tensor, y: torch.Tensor, mean=None):
    """A fresh exact GP on (x, y) with fixed hyperparameters, in eval mode (nothing cached yet)."""
    from botorch.models import SingleTaskGP

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # subsets of standardised data are not exactly standardised
        model = SingleTaskGP(x, y.unsqueeze(-1), outcome_transform=None, mean_module=mean)
    model.covar_module.lengthscale = 0.3
    model.likelihood.noise = 1e-3
    return model.eval()


def _prediction_times(make: Callable[[], Any], x_test: torch.Tensor, repeats: int) -> list[float]:
    """Seconds for the posterior mean and variance at x_test, each time on a freshly built model."""
    import gpytorch

    out = []
    for _ in range(repeats):
        model = make()
        with torch.no_grad(), gpytorch.settings.max_cholesky_size(10**6), gpytorch.settings.fast_pred_var(False):
            t0 = time.perf_counter()
            post = model.posterior(x_test)
            post.mean, post.variance  # noqa: B018 - evaluate both
            out.append(time.perf_counter() - t0)
    return out


def run_gp_scaling(sizes: Sequence[int], repeats: int, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    from benchmarks.campaign.machine import SimulatedMachine
    from benchmarks.campaign.scenarios import _shipped, _uniform, lcls_objective, simulation_ranges

    torch.set_num_threads(1)
    nn_model = _shipped("injector")
    free = {n: r for n, r in simulation_ranges().items() if r[0] < r[1]}
    constants = {n: r[0] for n, r in simulation_ranges().items() if r[0] == r[1]}
    expression, aliases = lcls_objective()
    f = SimulatedMachine(nn_model, list(free), constants, aliases, expression).true_objective
    lo, hi = (torch.tensor(v, dtype=torch.float64) for v in zip(*free.values()))
    unit = _uniform(torch.stack([torch.zeros_like(lo), torch.ones_like(lo)]), max(sizes) + N_TEST, seed)
    x_test, x_hist = unit[:N_TEST], unit[N_TEST:]
    y_hist = f(lo + x_hist * (hi - lo))
    mu, sd = float(y_hist.mean()), float(y_hist.std())
    y_hist = (y_hist - mu) / sd
    prior = _prior_mean(f, lo, hi, mu, sd)

    with torch.no_grad():
        nn_s = _timed(lambda: f(lo + x_test * (hi - lo)), max(50, repeats))
    nn_median = float(np.median(nn_s))
    _prediction_times(lambda: _gp(x_hist[:N_LOCAL], y_hist[:N_LOCAL], prior), x_test, 2)  # warm-up, not counted
    rows = []
    for n in tqdm(sizes, desc="gp-scaling", unit="n", disable=not progress):
        plain = _prediction_times(lambda: _gp(x_hist[:n], y_hist[:n]), x_test, repeats)
        with_prior = _prediction_times(lambda: _gp(x_hist[:N_LOCAL], y_hist[:N_LOCAL], prior), x_test, repeats)
        rows.append({"n": n, "gp_s": plain, "gp_nn_prior_s": with_prior,
                     "gp_over_nn": float(np.median(plain)) / nn_median,
                     "gp_nn_prior_over_nn": float(np.median(with_prior)) / nn_median})
    return {"nn_inference_s": nn_s, "nn_inference_median_s": nn_median, "n_test": N_TEST, "n_local": N_LOCAL,
            "dimension": len(free), "rows": rows}
