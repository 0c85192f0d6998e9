"""GP prediction time against the size of the historical data set (the paper's Fig. 'evaluation times').

Two ways to use n historical points: put them all into the GP (exact GP; its first prediction solves
an n × n system, O(n³)), or let the NN surrogate carry them and give the GP only the run's own few
points with the NN as prior mean (cost independent of n). Both GPs are the engine's own
(`service.engine.build_gp`). Times are for the posterior mean and variance on 100 test points from a
freshly built model (cold caches), single-threaded, exact Cholesky; they are normalised by the NN
prior's own inference time on the same 100 points. Hyperparameters stay at their initial values: they
do not change the cost of a prediction, so no fitting time is counted.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

N_TEST = 100
N_LOCAL = 10  # the run's own points, given to the GP that has the NN prior


def _prediction_times(make: Callable[[], Any], x_test: torch.Tensor, repeats: int) -> list[float]:
    """Seconds for the posterior mean and variance at x_test, each time on a freshly built model."""
    import gpytorch

    out = []
    for _ in range(repeats):
        model = make().eval()
        with torch.no_grad(), gpytorch.settings.max_cholesky_size(10**6), gpytorch.settings.fast_pred_var(False):
            t0 = time.perf_counter()
            posterior = model.posterior(x_test)
            posterior.mean, posterior.variance  # noqa: B018 - evaluate both
            out.append(time.perf_counter() - t0)
    return out


def run_gp_scaling(sizes: Sequence[int], repeats: int, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    from benchmarks.campaign.scenarios import _shipped, _uniform, lcls_objective
    from models.injector.channels import SIMULATION_STUDY_RANGES
    from service.engine import ObjectivePrior, build_gp

    torch.set_num_threads(1)
    ranges = SIMULATION_STUDY_RANGES
    expression, aliases = lcls_objective()
    f = ObjectivePrior(_shipped("injector"), list(ranges), {}, aliases, expression).eval()
    maximand = lambda x: -f(x)  # noqa: E731 - the engine's GP maximizes
    bounds = torch.tensor(list(zip(*ranges.values())), dtype=torch.float64)
    x = _uniform(bounds, max(sizes) + N_TEST, seed)
    x_test, x_hist = x[:N_TEST], x[N_TEST:]
    y_hist = maximand(x_hist)

    with torch.no_grad():
        nn_s = _timed(lambda: f(x_test), max(50, repeats))
    nn_median = float(np.median(nn_s))

    def with_prior():
        return build_gp(x_hist[:N_LOCAL], y_hist[:N_LOCAL], bounds, maximand, weight=1.0)

    _prediction_times(with_prior, x_test, 2)  # warm-up, not counted
    rows = []
    for n in tqdm(sizes, desc="gp-scaling", unit="n", disable=not progress):
        plain = _prediction_times(functools.partial(build_gp, x_hist[:n], y_hist[:n], bounds), x_test, repeats)
        prior = _prediction_times(with_prior, x_test, repeats)
        rows.append({"n": n, "gp_s": plain, "gp_nn_prior_s": prior,
                     "gp_over_nn": float(np.median(plain)) / nn_median,
                     "gp_nn_prior_over_nn": float(np.median(prior)) / nn_median})
    return {"nn_inference_s": nn_s, "nn_inference_median_s": nn_median, "n_test": N_TEST, "n_local": N_LOCAL,
            "dimension": len(ranges), "rows": rows}


def _timed(fn: Callable[[], Any], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out
