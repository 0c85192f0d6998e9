"""AnalyticLogEI: BoTorch's log EI values, and its gradient to rounding, from deep in the tail to far above."""

import torch
from botorch.acquisition.analytic import LogExpectedImprovement
from botorch.models import SingleTaskGP

from service.engine.log_ei import AnalyticLogEI


def test_values_and_gradients_agree_with_botorch():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(12, 2, generator=g, dtype=torch.float64)
    y = torch.sin(6 * x).sum(-1, keepdim=True)
    gp = SingleTaskGP(x, y)
    gp.eval()
    # best_f from below the data to far above it: u from +39 down to −210
    for best_f in (-3.0, 0.5, 1.9, 20.0):
        X = torch.rand(64, 1, 2, generator=g, dtype=torch.float64) * 1.4 - 0.2
        ours_x, theirs_x = X.clone().requires_grad_(True), X.clone().requires_grad_(True)
        ours = AnalyticLogEI(gp, best_f)(ours_x)
        theirs = LogExpectedImprovement(gp, best_f)(theirs_x)
        torch.testing.assert_close(ours, theirs, rtol=0, atol=0)
        (ours_grad,) = torch.autograd.grad(ours.sum(), ours_x)
        (theirs_grad,) = torch.autograd.grad(theirs.sum(), theirs_x)
        assert theirs_grad.abs().max() > 0
        torch.testing.assert_close(ours_grad, theirs_grad, rtol=1e-8, atol=1e-10)
