"""The hyperparameter fit's objective in closed form: the negative marginal log likelihood and its gradient.

GPyTorch's ExactMarginalLogLikelihood with autograd costs about 2 ms per evaluation at n = 50
(about 0.6 ms of it the backward pass) and a warm fit takes 5-70 iterations:
most of a constant-prior step. For the GP that `service.engine.gp.build_gp` makes, the gradient has a
closed form, from one Cholesky factor and its inverse,

    ∂(−log p)/∂K = ½ (K⁻¹ − α αᵀ),  α = K⁻¹ (y − m),

chained to the lengthscales (∂K_ik/∂ℓ_j = K_ik (x_ij − x_kj)² / ℓ_j³), the noise (∂K/∂σ² = I) and the
mean's constant, plus the log-normal hyperpriors. `MarginalLikelihood` computes the value as GPyTorch
does (the same centred distances, the same jitter on a failed factorization, the hyperpriors' own
log_prob), and agrees with it to rounding (tests/service/engine/test_likelihood.py). Beyond GPyTorch's
max_cholesky_size (800 points), where GPyTorch switches to iterative solves, it stays exact.

`supports(mll)` says whether a marginal likelihood is of the kind covered; others keep GPyTorch's.
"""

from __future__ import annotations

import math

import torch
from gpytorch.means import ConstantMean
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import LogNormalPrior, NormalPrior
from linear_operator.utils.cholesky import psd_safe_cholesky
from torch import Tensor

from service.engine import closed_form
from service.engine.prior import LEARNED_WEIGHT, PriorMean

# The GP's hyperparameters by name (raw values are the values: no constraint transforms, see supports);
# the noise variance in standardized outcome units.
NOISE, LENGTHSCALES = "likelihood.noise_covar.raw_noise", "covar_module.raw_lengthscale"
_PARAMETERS = [NOISE, "mean_module.raw_constant", LENGTHSCALES]


def supports(mll: ExactMarginalLogLikelihood) -> bool:
    """Whether `MarginalLikelihood` covers `mll`: build_gp's GP (closed_form.supports), constraints
    left to the optimizer's bounds (so a parameter's value is its raw value), log-normal hyperpriors on
    the lengthscales and the noise, and a normal one on a learned prior weight."""
    gp = mll.model
    if not (closed_form.supports(gp) and isinstance(gp.mean_module, ConstantMean)):
        return False
    learned = isinstance(gp.mean_module, PriorMean) and gp.mean_module.learned
    priors = {name: prior for name, _, prior, *_ in gp.named_priors()}
    expected = {"covar_module.lengthscale_prior": LogNormalPrior, "likelihood.noise_covar.noise_prior": LogNormalPrior}
    if learned:
        expected["mean_module.weight_prior"] = NormalPrior
    names = [name for name, _ in gp.named_parameters()]
    return (
        not any(constraint.enforced for _, constraint in gp.named_constraints())
        and set(priors) <= set(expected)
        and all(isinstance(prior, expected[name]) for name, prior in priors.items())
        and sorted(names) == sorted(_PARAMETERS + ([LEARNED_WEIGHT] if learned else []))
        and not list(gp.added_loss_terms())
    )


class MarginalLikelihood:
    """−log p(y | X, θ) / n with its hyperpriors, as a BoTorch fit closure: called with no
    arguments, returns the value and the gradients of `parameters` (those of the model in `mll`).

    Build it with the model in train mode (its training inputs untransformed); the training data
    and the prior's values at them are read once.
    """

    def __init__(self, mll: ExactMarginalLogLikelihood, parameters: dict[str, Tensor]):
        if not supports(mll):
            raise TypeError("MarginalLikelihood covers build_gp's GP only (see likelihood.supports)")
        gp = mll.model
        self._kernel, self._noise_model, self._mean = gp.covar_module, gp.likelihood.noise_covar, gp.mean_module
        with torch.no_grad():
            self._x = gp.transform_inputs(gp.train_inputs[0])
            self._y = gp.train_targets
            # The mean is affine in the constant c and the weight w: w·T(m(x)) + s·c, with s = 1 − w for a
            # fixed weight, 1 for a learned one (PriorMean), and w·T(m) = 0, s = 1 at the constant prior.
            if isinstance(self._mean, PriorMean):
                self._prior_values = self._mean.standardized_prior(self._x)
            else:
                self._prior_values = torch.zeros_like(self._y)
        owners = {
            id(self._kernel.raw_lengthscale): "lengthscale",
            id(self._noise_model.raw_noise): "noise",
            id(self._mean.raw_constant): "constant",
        }
        if isinstance(self._mean, PriorMean) and self._mean.learned:
            owners[id(self._mean.raw_weight)] = "weight"
        unknown = [name for name, p in parameters.items() if id(p) not in owners]
        if unknown:
            raise ValueError(
                f"MarginalLikelihood: parameters {unknown} are not the lengthscales, noise, constant or weight"
            )
        self._order = [owners[id(p)] for p in parameters.values()]

    def __call__(self) -> tuple[Tensor, tuple[Tensor, ...]]:
        """The value and the gradients of `parameters`, in their order, without autograd."""
        with torch.no_grad():
            value, grads = self._value_and_gradient()
        return value, tuple(grads[name] for name in self._order)

    def _weight_and_share(self) -> tuple[Tensor, Tensor]:
        if isinstance(self._mean, PriorMean):
            return self._mean.weight, self._mean.constant_share
        return torch.zeros((), dtype=self._y.dtype), torch.ones((), dtype=self._y.dtype)

    def _value_and_gradient(self) -> tuple[Tensor, dict[str, Tensor]]:
        x, y, n = self._x, self._y, len(self._y)
        lengthscale = self._kernel.raw_lengthscale  # [1, d]: unconstrained by transform (see supports)
        noise = self._noise_model.raw_noise  # [1]
        constant = self._mean.raw_constant
        weight, share = self._weight_and_share()
        z = x / lengthscale
        gram = closed_form.rbf_gram(z - z.mean(0))
        chol = psd_safe_cholesky(gram + noise * torch.eye(n, dtype=x.dtype))
        residual = y - (weight * self._prior_values + share * constant)
        alpha = torch.cholesky_solve(residual.unsqueeze(-1), chol).squeeze(-1)
        log_likelihood = -0.5 * (residual @ alpha + 2 * chol.diagonal().log().sum() + n * math.log(2 * math.pi))

        d_gram = 0.5 * (torch.cholesky_inverse(chol) - torch.outer(alpha, alpha))  # ∂(−log p)/∂K
        weighted = d_gram * gram
        # Σ_ik W_ik (x_ij − x_kj)² for symmetric W, without the n × n × d differences.
        squared_distances = 2 * (weighted.sum(0) @ x.square() - (x * (weighted @ x)).sum(0))
        grads = {
            "lengthscale": squared_distances.unsqueeze(0) / lengthscale**3,
            "noise": d_gram.diagonal().sum().reshape(1),
            "constant": (-share * alpha.sum()).reshape(constant.shape),
        }
        if isinstance(self._mean, PriorMean) and self._mean.learned:
            grads["weight"] = (-(alpha @ self._prior_values)).reshape(weight.shape)
            prior = self._mean.weight_prior
            log_likelihood = log_likelihood + prior.log_prob(weight).sum()
            grads["weight"] = grads["weight"] + (weight - prior.loc) / prior.scale**2
        for name, module, value in (("lengthscale", self._kernel, lengthscale), ("noise", self._noise_model, noise)):
            prior = getattr(module, f"{name}_prior", None)
            if prior is not None:
                log_likelihood = log_likelihood + prior.log_prob(value).sum()
                grads[name] = grads[name] - _log_normal_slope(prior, value)
        return -log_likelihood / n, {name: g / n for name, g in grads.items()}


def _log_normal_slope(prior: LogNormalPrior, value: Tensor) -> Tensor:
    """∂ log p(v) / ∂v of a log-normal prior: −(1 + (log v − μ) / s²) / v."""
    loc, scale = prior.loc, prior.scale
    return -(1 + (value.log() - loc) / scale**2) / value
