"""The NN prior inside the GP: how any torch module in physical units becomes a GPyTorch mean.

The prior-mean contract: the module sees physical units in problem order, fixed
variables included; it always runs in eval mode (dropout off), also while the GP is fitted in
train mode; its weights get no gradient; its output is put through the GP's own outcome transform,
so that prior and data live in one space.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from gpytorch.constraints import Interval
from gpytorch.means import ConstantMean
from gpytorch.priors import NormalPrior
from torch import Tensor, nn

from service.problem import Problem


class PriorFunction:
    """A prior module as the engine calls it. Deliberately not an `nn.Module`: the GP must not
    register the prior's weights (the hyperparameter fit would see them) nor switch its mode."""

    def __init__(self, module: nn.Module, problem: Problem, sign: float | None = None):
        """`sign`: of the maximand, the objective's by default (a constraint's model is not flipped: +1)."""
        if not isinstance(module, nn.Module):
            raise TypeError(f"prior must be a torch.nn.Module, got {type(module).__name__}")
        self.module = module
        self.sign = problem.objective.sign if sign is None else sign
        self._held = torch.tensor(problem.held(), dtype=torch.float64)
        self._free = torch.tensor(problem.free)
        self._all_free = len(problem.free) == len(problem.variables)
        dtypes = {t.dtype for t in [*module.parameters(), *module.buffers()] if t.is_floating_point()}
        # float64 unless the module holds only lower-precision tensors (a float32 network): then its dtype
        self._dtype = next(iter(dtypes)) if len(dtypes) == 1 else torch.float64
        # The prior's values are no finer than its least precise tensor (a float32 network: relative 1e-7).
        self.resolution = max(torch.finfo(d).eps for d in dtypes or {torch.float64})
        # The acquisition optimizer calls the prior hundreds of times per step: look its parts up once.
        self._submodules = list(module.modules())
        self._parameters = dict(module.named_parameters())

    def __call__(self, x: Tensor) -> Tensor:
        """Objective values `[...]` at `x` `[..., n_variables]` in physical units, float64."""
        with _eval_mode(self._submodules):
            if any(p.requires_grad for p in self._parameters.values()):  # detached copies: no gradient reaches them
                params = {name: p.detach() for name, p in self._parameters.items()}
                buffers = dict(self.module.named_buffers())
                y = torch.func.functional_call(self.module, (params, buffers), (x.to(self._dtype),))
            else:  # a frozen model (every loaded one): a plain call, without functional_call's re-binding
                y = self.module(x.to(self._dtype))
        if y.shape == (*x.shape[:-1], 1):
            y = y.squeeze(-1)
        if y.shape != x.shape[:-1]:
            raise ValueError(
                f"prior maps inputs {tuple(x.shape)} to {tuple(y.shape)}; expected {tuple(x.shape[:-1])}: "
                "one objective value per point"
            )
        return y.to(torch.float64)

    def maximand(self, x_free: Tensor) -> Tensor:
        """`sign · m(x)` on the free variables, fixed ones filled in: what BoTorch maximizes."""
        return self.sign * self(self.fill(x_free))

    def fill(self, x_free: Tensor) -> Tensor:
        """Free variables `[..., n_free]` to every variable `[..., n_variables]`, the fixed ones at their values."""
        if self._all_free:
            return x_free
        x = self._held.to(x_free).expand(*x_free.shape[:-1], -1).clone()
        x[..., self._free] = x_free
        return x


LEARNED_WEIGHT = "mean_module.raw_weight"  # a learned w among the GP's hyperparameters


class PriorMean(ConstantMean):
    """m'(x) = w · T(m(x)) + (1 − w) · c, with T the GP's Standardize and c its trainable constant; with
    a learned weight (`weight_spread` given), m'(x) = w · T(m(x)) + c with w a hyperparameter in
    [0, 1] under a Normal(1, weight_spread) hyperprior, fitted with the others.

    Inputs arrive normalized; the GP's own Normalize is undone before the prior. Both transforms are
    the model's own objects, held in a tuple so that they are not registered twice.
    """

    def __init__(
        self,
        prior: Callable[[Tensor], Tensor],
        normalize: Normalize,
        standardize: Standardize,
        weight: float,
        batch_shape: torch.Size = torch.Size(),
        weight_spread: float | None = None,
    ):
        super().__init__(batch_shape=batch_shape)
        self._prior = prior
        self._transforms = (normalize, standardize)
        self.learned = weight_spread is not None
        w = torch.tensor(float(weight), dtype=torch.float64)
        if weight_spread is None:
            self.register_buffer("raw_weight", w)
        else:
            # bounds for L-BFGS-B, not a transform: the value is the raw value (as for the noise and lengthscales)
            self.register_parameter("raw_weight", nn.Parameter(w.expand(*batch_shape, 1).clone()))
            self.register_constraint("raw_weight", Interval(0.0, 1.0, transform=None))
            self.register_prior("weight_prior", NormalPrior(1.0, weight_spread), "raw_weight")
        self._memo: tuple[Tensor, Tensor] | None = None

    @property
    def weight(self) -> Tensor:
        """w: a scalar, or `[*batch, 1]` when learned; either broadcasts against the mean's `[..., n]`."""
        return self.raw_weight

    @property
    def constant_share(self) -> Tensor:
        """The constant's coefficient in the mean: 1 − w, or 1 with a learned weight."""
        return torch.ones_like(self.weight) if self.learned else 1 - self.weight

    def forward(self, x: Tensor) -> Tensor:
        """m'(x) at normalized inputs `x` `[..., n, d]`: `[..., n]`."""
        return self.weight * self.standardized_prior(x) + self.constant_share * super().forward(x)

    def at_physical(self, x: Tensor) -> Tensor:
        """`forward` at physical inputs `[..., d]` (not normalized ones), without the memo: the closed-form
        posterior's path, which has the physical points at hand and so skips a normalize round trip."""
        return self.weight * self._standardized(self._prior(x)) + self.constant_share * self.constant

    def standardized_prior(self, x: Tensor) -> Tensor:
        """T(m(x)) at normalized inputs `x` `[..., n, d]`: `[..., n]`, from the memo where `x` starts
        with the remembered training inputs."""
        return self._standardized(self._prior_at(x))

    def _standardized(self, prior_values: Tensor) -> Tensor:
        _, standardize = self._transforms
        return (prior_values - standardize.means[..., 0]) / standardize.stdvs[..., 0]

    def remember(self, train_x: Tensor) -> None:
        """Evaluate the prior once at the (normalized) training inputs.

        GPyTorch evaluates the mean on [training inputs; test inputs] at every posterior call, so
        without this the NN would rerun on all n training points for every acquisition evaluation.
        """
        with torch.no_grad():
            self._memo = (train_x, self._evaluate(train_x))

    def _prior_at(self, x: Tensor) -> Tensor:
        if self._memo is not None:
            key, value = self._memo
            n = key.shape[-2]
            if x.shape[-2] >= n and bool((x[..., :n, :] == key).all()):
                head = value.expand(*x.shape[:-2], n)
                if x.shape[-2] == n:  # the training inputs alone: every step of the hyperparameter fit
                    return head
                return torch.cat([head, self._evaluate(x[..., n:, :])], dim=-1)
        return self._evaluate(x)

    def _evaluate(self, x: Tensor) -> Tensor:
        normalize, _ = self._transforms
        return self._prior(normalize.untransform(x))


@contextmanager
def _eval_mode(modules: list[nn.Module]) -> Iterator[None]:
    """Eval mode for the call, then every submodule's own mode back (a calibration wrapper may train
    its offset layers while its frozen NN stays in eval). Flags are set directly: `.eval()` would walk
    the module tree once more per call."""
    modes = [m.training for m in modules]
    if not any(modes):
        yield
        return
    for m in modules:
        m.training = False
    try:
        yield
    finally:
        for m, training in zip(modules, modes):
            m.training = training
