"""The fitted GP's posterior at single points (q = 1) in plain torch, from a cached Cholesky factor.

The acquisition optimizer evaluates the posterior one to two hundred times per step, at batches of
a few points. Through GPyTorch each evaluation costs 2-3 ms at n ≤ a few hundred, almost all of it
framework overhead (lazy tensors, prediction strategies, module traversal); the arithmetic is a
kernel row, a triangular solve and the prior mean. `ClosedFormGP` does the arithmetic directly,
reading the hyperparameters, the input normalization and the mean from the GP's own modules (the NN
prior is called at the physical points, which skips a normalize round trip), and agrees with
`SingleTaskGP.posterior` to rounding (tests/service/engine/test_closed_form.py). The hyperparameter
fit's objective has its own closed form: service.engine.likelihood.

It covers the GP that `service.engine.gp.build_gp` makes: RBF kernel, homoskedastic Gaussian
noise, Normalize and Standardize, no batch dimensions; `supports(gp)` says whether a model is one.
"""

from __future__ import annotations

from typing import Any

import gpytorch
import torch
from botorch.models import SingleTaskGP
from botorch.models.model import Model
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.posteriors import Posterior
from gpytorch.kernels import RBFKernel
from gpytorch.likelihoods import GaussianLikelihood
from gpytorch.likelihoods.noise_models import HomoskedasticNoise
from linear_operator.utils.cholesky import psd_safe_cholesky
from torch import Tensor

from service.engine.prior import PriorMean


def supports(gp: Model) -> bool:
    """Whether `gp` is a GP of the kind `build_gp` makes, which `ClosedFormGP` covers."""
    return (
        isinstance(gp, SingleTaskGP)
        and isinstance(gp.covar_module, RBFKernel)
        and isinstance(gp.likelihood, GaussianLikelihood)
        and isinstance(gp.likelihood.noise_covar, HomoskedasticNoise)
        and isinstance(getattr(gp, "input_transform", None), Normalize)
        and isinstance(getattr(gp, "outcome_transform", None), Standardize)
        and gp.train_inputs[0].dim() == 2
    )


class NormalPosterior(Posterior):
    """Independent normals `[..., q, m]` (m outputs at q points): the mean and variance of each."""

    def __init__(self, mean: Tensor, variance: Tensor):
        self._mean, self._variance = mean, variance

    @property
    def mean(self) -> Tensor:
        """The mean of each point and output."""
        return self._mean

    @property
    def variance(self) -> Tensor:
        """The variance of each point and output."""
        return self._variance

    @property
    def device(self) -> torch.device:
        """The mean's device."""
        return self._mean.device

    @property
    def dtype(self) -> torch.dtype:
        """The mean's dtype."""
        return self._mean.dtype

    def rsample(self, sample_shape: torch.Size | None = None) -> Tensor:
        """Independent normal draws `[*sample_shape, *mean.shape]`; None or an empty shape draws one, as `[1]`."""
        shape = torch.Size(sample_shape or [1])
        noise = torch.randn(shape + self._mean.shape, dtype=self.dtype, device=self.device)
        return self._mean + self._variance.sqrt() * noise


class ClosedFormGP(Model):
    """The latent posterior of a fitted, eval-mode GP (see `supports`) at each point on its own, as
    a BoTorch Model for the analytic (q = 1) acquisition functions.

    Holds no submodules, so an acquisition's per-call `.to(X)` has nothing to walk. Build it after
    the last change to the GP: it caches the training data's Cholesky factor.
    """

    def __init__(self, gp: SingleTaskGP):
        super().__init__()
        if gp.training or not supports(gp):
            raise TypeError("ClosedFormGP needs an eval-mode GP of build_gp's kind (see closed_form.supports)")
        normalize, standardize = gp.input_transform, gp.outcome_transform
        assert isinstance(normalize, Normalize) and isinstance(standardize, Standardize)  # supports() said so
        # Normalize's affine map read once: its module call checks shapes and moves itself per call.
        self._offset, self._coefficient = normalize.offset.detach(), normalize.coefficient.detach()
        # the mean as bound methods: a module attribute would be a submodule for `.to(X)` to walk
        mean = gp.mean_module
        self._mean_at_physical = mean.at_physical if isinstance(mean, PriorMean) else None
        self._mean_at_normalized = mean.__call__
        with torch.no_grad():
            x = gp.train_inputs[0]  # normalized: BoTorch transforms them when the model goes to eval
            self._lengthscale = gp.covar_module.lengthscale.reshape(-1)
            scaled = x / self._lengthscale
            self._center = scaled.mean(0)  # distances between centred points, as GPyTorch computes them
            self._x = scaled - self._center
            noise = gp.likelihood.noise.reshape(())
            self._chol = psd_safe_cholesky(rbf_gram(self._x) + noise * torch.eye(len(x), dtype=x.dtype))
            residual = (gp.train_targets - gp.mean_module(x)).unsqueeze(-1)
            self._alpha = torch.cholesky_solve(residual, self._chol).squeeze(-1)
        self._y_mean, self._y_std = standardize.means[..., 0], standardize.stdvs[..., 0]
        self._min_variance = gpytorch.settings.min_variance.value(x.dtype)

    @property
    def num_outputs(self) -> int:
        """1: the GP's single output."""
        return 1

    def posterior(self, X: Tensor, output_indices: list[int] | None = None, observation_noise: bool | Tensor = False,
                  posterior_transform: object = None, **kwargs: Any) -> NormalPosterior:
        """The latent f's posterior at `X` `[..., q, d]` (physical units): mean and variance `[..., q, 1]`."""
        if output_indices not in (None, [0]) or observation_noise is not False or posterior_transform is not None:
            raise NotImplementedError("ClosedFormGP: the latent posterior of the single output only")
        z = (X - self._offset) / self._coefficient
        k = _rbf(z / self._lengthscale - self._center, self._x)  # [..., q, n]
        prior = self._mean_at_physical(X) if self._mean_at_physical is not None else self._mean_at_normalized(z)
        mean = prior + k @ self._alpha
        v = torch.linalg.solve_triangular(self._chol, k.transpose(-1, -2), upper=False)  # [..., n, q]
        variance = (1.0 - v.square().sum(-2)).clamp_min(self._min_variance)
        mean = mean * self._y_std + self._y_mean
        return NormalPosterior(mean.unsqueeze(-1), (variance * self._y_std**2).unsqueeze(-1))


def _rbf(a: Tensor, b: Tensor) -> Tensor:
    """exp(-|a - b|² / 2) between the rows of `a` `[..., m, d]` and `b` `[n, d]`, both already
    divided by the lengthscales."""
    d2 = (a.square().sum(-1, keepdim=True) - 2 * a @ b.T + b.square().sum(-1)).clamp_min(0.0)
    return torch.exp(-0.5 * d2)


def rbf_gram(a: Tensor) -> Tensor:
    """`_rbf(a, a)` with the exact zero distance on the diagonal (as GPyTorch sets it)."""
    d2 = (a.square().sum(-1, keepdim=True) - 2 * a @ a.T + a.square().sum(-1)).clamp_min(0.0)
    return torch.exp(-0.5 * d2.fill_diagonal_(0.0))


class Stacked(Model):
    """Independent single-output models (ClosedFormGP or SingleTaskGP) as one multi-output model,
    outputs in the given order: the objective and constraint models for the constrained acquisitions.

    Holds its members in a tuple, not as submodules: an acquisition's per-call `.to(X)` has nothing to walk.
    """

    def __init__(self, models: tuple[Model, ...]):
        super().__init__()
        self._members = tuple(models)

    @property
    def num_outputs(self) -> int:
        """One output per member."""
        return len(self._members)

    def posterior(self, X: Tensor, output_indices: list[int] | None = None, observation_noise: bool | Tensor = False,
                  posterior_transform: object = None, **kwargs: Any) -> NormalPosterior:
        """Means and variances `[..., q, m]` of the members' latent posteriors at `X` (physical units)."""
        if output_indices is not None or observation_noise is not False or posterior_transform is not None:
            raise NotImplementedError("Stacked: the latent posteriors of all outputs only")
        parts: list = [m.posterior(X) for m in self._members]  # Gaussian posteriors: mean and variance
        return NormalPosterior(torch.cat([p.mean for p in parts], -1), torch.cat([p.variance for p in parts], -1))
