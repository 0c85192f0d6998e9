"""The ask/tell engine: suggest() proposes setpoints, observe() takes a measured objective."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import structlog
import torch
from botorch.models import SingleTaskGP
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter
from torch import Tensor, nn
from torch.quasirandom import SobolEngine

from service.cancel import CancelCheck
from service.engine import closed_form
from service.engine.acquisition import (
    Acquisition,
    LogEI,
    OptimizerSettings,
    UnitCube,
    inside,
    maximize,
    prior_optima,
)
from service.engine.gp import (
    FitResult,
    FitSettings,
    Hyperparameters,
    build_gp,
    fit_gp,
    hyperparameters,
    load_hyperparameters,
)
from service.engine.policies import FixedWeight, PriorQuality, WeightPolicy
from service.engine.prior import PriorFunction
from service.problem import Problem

_log = structlog.get_logger(__name__)


class EngineSettings(BaseModel):
    model_config = ConfigDict(frozen=True)

    fit: FitSettings = FitSettings()
    optimizer: OptimizerSettings = OptimizerSettings()
    # torch intra-op threads while suggest() runs (None: the process's setting). The engine's tensors
    # are small, so more threads only add synchronization; on a loaded 2-core box, 2 threads made
    # suggest() 10-25x slower than 1 (measured with the former benchmarks/engine_speed.py).
    threads: int | None = Field(1, gt=0)


class EngineState(BaseModel):
    """Where the engine stands after the latest observe() / suggest()."""

    step: int  # the policy step: observations so far, initial points included (see policies.py)
    n_observations: int
    prior_r: float | None  # Pearson r of prior predictions vs observations; None until defined
    prior_mae: float | None  # mean |y - m(x)|, objective units
    prior_w: float  # weight of the prior in the next suggestion; 0 without a prior
    fit_ok: bool  # False if the latest hyperparameter fit failed (fit_message says what was kept)
    fit_message: str
    fit_s: float  # seconds of the latest fit
    acq_s: float  # seconds of the latest acquisition optimization (prior seeding included)
    best_x: dict[str, float] | None
    best_y: float | None


class Engine:
    """NN-prior Bayesian optimization over a `Problem`, one point at a time."""

    def __init__(
        self,
        problem: Problem | Mapping[str, Any],
        prior: nn.Module | None = None,
        weight: WeightPolicy | Mapping[str, Any] = FixedWeight(),
        acquisition: Acquisition | Mapping[str, Any] = LogEI(),
        seed: int = 0,
        settings: EngineSettings = EngineSettings(),
    ):
        self.problem = Problem.model_validate(problem)
        self.weight: WeightPolicy = TypeAdapter(WeightPolicy).validate_python(weight)
        self.acquisition: Acquisition = TypeAdapter(Acquisition).validate_python(acquisition)
        self.seed = seed
        self.settings = settings
        self._free = self.problem.free
        self._bounds = torch.tensor(self.problem.free_bounds(), dtype=torch.float64)
        self._cube = UnitCube(self._bounds)
        self._x: list[Tensor] = []  # every variable, physical units
        self._y: list[float] = []
        self._m: list[float] = []  # the prior's prediction at each x
        self._prior: PriorFunction | None = None
        self._prior_optima: Tensor | None = None  # the prior's own maxima within the bounds: found once per prior
        self._model: SingleTaskGP | None = None  # None when stale: refitted lazily on demand
        self._hyper: Hyperparameters | None = None  # last good fit, the next fit's warm start
        self._fit = FitResult(True, "not fitted yet", 0.0)
        self._acq_s = 0.0
        self.set_prior(prior)

    @classmethod
    def from_evaluations(
        cls,
        problem: Problem | Mapping[str, Any],
        evaluations: Sequence[tuple[Mapping[str, float], float]],
        hyperparameters: Mapping[str, Tensor] | None = None,
        **kwargs: Any,
    ) -> Engine:
        """An engine holding `evaluations`, fitted once; with `hyperparameters` (from another engine's
        `.hyperparameters`) it is not refitted, and so has exactly that engine's posterior."""
        engine = cls(problem, **kwargs)
        for x, y in evaluations:
            engine.observe(x, y)
        if hyperparameters is not None:
            engine._hyper = {name: t.detach().clone() for name, t in hyperparameters.items()}
        if engine._y:
            with _threads(engine.settings.threads):
                engine._fitted(refit=hyperparameters is None)
        return engine

    # --- tell -------------------------------------------------------------------------------------

    def observe(self, x: Mapping[str, float], y: float) -> None:
        """Add one evaluation: `x` maps every free variable's name to its value (physical units; fixed
        variables may be left out), `y` is the measured objective in its own units and direction.

        Raises ValueError, and adds nothing, if y is not finite or x is outside the bounds.
        """
        point = torch.tensor(self.problem.point(x, what="x"), dtype=torch.float64)
        value = _finite(y, self.problem.objective.name)
        prediction = float(self._predict_prior(point.unsqueeze(0))[0]) if self._prior else math.nan
        self._x.append(point)
        self._y.append(value)
        self._m.append(prediction)
        self._model = None
        _log.debug("observe", n=len(self._y), y=value, prior=prediction if self._prior else None)

    def set_prior(self, module: nn.Module | None) -> None:
        """Use `module` as the prior mean from now on (None: constant prior), e.g. after a recalibration."""
        self._prior = PriorFunction(module, self.problem) if module is not None else None
        self._prior_optima = None
        if self._x:
            self._m = self._predict_prior(torch.stack(self._x)).tolist() if self._prior else [math.nan] * len(self._x)
        self._model = None

    # --- ask --------------------------------------------------------------------------------------

    def suggest(
        self, current: Mapping[str, float] | None = None, cancelled: CancelCheck | None = None
    ) -> dict[str, float]:
        """The next setpoints: {name: value} of every variable, in problem order and physical units,
        inside bounds ∩ the max-travel box (so a guard with the same variables accepts the write).

        The box is centred on `current` (where the machine is, {name: value}, may lie outside the
        bounds by up to one max_travel) if given, else on the last evaluated point; with neither it
        is the bounds. Fits the GP if the data changed since the last fit.

        `cancelled` (e.g. an ABORT event's is_set) is asked at every step of the fit and every
        evaluation of the acquisition: once it is true, suggest() raises service.cancel.Cancelled
        within milliseconds, and the engine is as it was before the call (ready for the next one).
        """
        box = self._box(current)
        seed = _step_seed(self.seed, len(self._y))
        w = self.prior_weight
        with _threads(self.settings.threads):
            if not self._y:
                self._fit = FitResult(True, "no data to fit", 0.0)
            model = self._fitted(cancelled=cancelled) if self._y else None
            t0 = time.perf_counter()
            # BoTorch draws restart points from the global RNG: seed it per step, and leave the caller's alone.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                x_free = self._maximize(model, box, w, seed, cancelled)
            self._acq_s = time.perf_counter() - t0
        _log.debug("suggest", n=len(self._y), w=w, fit_s=self._fit.seconds, acq_s=self._acq_s)
        return self.problem.as_dict(self._fill(x_free).tolist())

    def _maximize(
        self, model: SingleTaskGP | None, box: Tensor, w: float, seed: int, cancelled: CancelCheck | None
    ) -> Tensor:
        seeds = torch.empty(0, len(self._free), dtype=torch.float64)
        if self._prior is not None and w > 0:
            seeds = inside(self._optima_of_prior(cancelled), box)  # projected into this step's max-travel box
        if model is not None:
            gp = closed_form.ClosedFormGP(model) if closed_form.supports(model) else model
            acq = self.acquisition.build(gp, best_f=max(self._internal_y()))
            return maximize(acq, box, self._cube, seeds, self.settings.optimizer, seed, cancelled)
        if self._prior is not None and len(seeds):  # no data: the posterior is the prior, its optimum the best guess
            with torch.no_grad():
                return seeds[self._prior.maximand(seeds).argmax()]
        u = SobolEngine(len(self._free), scramble=True, seed=seed).draw(1, dtype=torch.float64)[0]
        return inside(box[0] + u * (box[1] - box[0]), box)

    def _optima_of_prior(self, cancelled: CancelCheck | None = None) -> Tensor:
        """The prior's local maxima within the bounds. They depend on the prior and the bounds alone
        (not on the data, the weight or the box), so they are searched once per prior, seeded by the
        engine's seed: an engine rebuilt from the same evaluations finds the same ones."""
        assert self._prior is not None
        if self._prior_optima is None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed)
                self._prior_optima = prior_optima(
                    self._prior.maximand, self._bounds, self._cube, self.settings.optimizer, self.seed, cancelled
                )
        return self._prior_optima

    # --- inspect ----------------------------------------------------------------------------------

    @property
    def prior(self) -> nn.Module | None:
        return self._prior.module if self._prior else None

    @property
    def quality(self) -> PriorQuality:
        if self._prior is None:
            return PriorQuality(step=len(self._y), r=None, mae=None)
        return PriorQuality.of(self._m, self._y)

    @property
    def prior_weight(self) -> float:
        return self.weight.weight(self.quality) if self._prior is not None else 0.0

    @property
    def model(self) -> SingleTaskGP | None:
        """The GP on the evaluations so far (fitted now if they changed); None without data."""
        return self._fitted() if self._y else None

    @property
    def hyperparameters(self) -> Hyperparameters | None:
        """The last successfully fitted hyperparameters (what the next fit starts from)."""
        return {k: v.clone() for k, v in self._hyper.items()} if self._hyper is not None else None

    @property
    def evaluations(self) -> list[tuple[dict[str, float], float]]:
        return [(self.problem.as_dict(x.tolist()), y) for x, y in zip(self._x, self._y)]

    @property
    def state(self) -> EngineState:
        quality = self.quality
        best = int(np.argmax(self._internal_y())) if self._y else None
        return EngineState(
            step=quality.step,
            n_observations=len(self._y),
            prior_r=quality.r,
            prior_mae=quality.mae,
            prior_w=self.prior_weight,
            fit_ok=self._fit.ok,
            fit_message=self._fit.message,
            fit_s=self._fit.seconds,
            acq_s=self._acq_s,
            best_x=self.problem.as_dict(self._x[best].tolist()) if best is not None else None,
            best_y=self._y[best] if best is not None else None,
        )

    def prior_prediction(self, x: Mapping[str, float]) -> float | None:
        """The prior's objective at x (bounds checked), or None with the constant prior."""
        if self._prior is None:
            return None
        point = torch.tensor(self.problem.point(x, what="x"), dtype=torch.float64)
        return float(self._predict_prior(point.unsqueeze(0))[0])

    def predict(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and standard deviation, objective units, at `x` `[..., n_variables]` (physical)."""
        model = self.model
        if model is None:
            raise RuntimeError("predict: no observations yet")
        with torch.no_grad():
            posterior = model.posterior(x.to(torch.float64)[..., self._free])
        sign = self.problem.objective.sign
        return sign * posterior.mean.squeeze(-1), posterior.variance.squeeze(-1).sqrt()

    # --- internals --------------------------------------------------------------------------------

    def _fitted(self, refit: bool = True, cancelled: CancelCheck | None = None) -> SingleTaskGP:
        if self._model is not None:
            return self._model
        x = torch.stack(self._x)[:, self._free]
        y = torch.tensor(self._internal_y(), dtype=torch.float64)
        prior = self._prior.maximand if self._prior else None
        model = build_gp(x, y, self._bounds, prior, self.prior_weight)
        if refit:
            self._fit = fit_gp(model, self.settings.fit, start=self._hyper, cancelled=cancelled)
            if self._fit.ok:
                self._hyper = hyperparameters(model)
            else:
                _log.warning("fit failed", n=len(self._y), message=self._fit.message)
        else:
            assert self._hyper is not None  # from_evaluations gives them when it does not refit
            load_hyperparameters(model, self._hyper)
            model.eval()
            self._fit = FitResult(True, "hyperparameters given, not refitted", 0.0)
        self._model = model
        return model

    def _internal_y(self) -> list[float]:
        sign = self.problem.objective.sign
        return [sign * y for y in self._y]

    def _predict_prior(self, x: Tensor) -> Tensor:
        assert self._prior is not None
        with torch.no_grad():
            return self._prior(x)

    def _fill(self, x_free: Tensor) -> Tensor:
        x = torch.tensor(self.problem.held(), dtype=torch.float64)
        x[self._free] = x_free
        return x

    def _box(self, current: Mapping[str, float] | None) -> Tensor:
        """bounds ∩ the max-travel box around the anchor, `2 x d_free` (see `Variable.reach`)."""
        if current is not None:
            anchor = self.problem.anchor(current)
        elif self._x:
            anchor = self._x[-1][self._free].tolist()
        else:
            return self._bounds.clone()
        free = [self.problem.variables[i] for i in self._free]
        return torch.tensor([v.reach(a) for v, a in zip(free, anchor)], dtype=torch.float64).T


@contextmanager
def _threads(n: int | None) -> Iterator[None]:
    previous = torch.get_num_threads()
    if n is None or n == previous:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _finite(y: Any, name: str) -> float:
    if isinstance(y, bool):
        raise ValueError(f"objective {name}: {y!r} is not a number")
    try:
        value = float(y)
    except (TypeError, ValueError):
        raise ValueError(f"objective {name}: {y!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"objective {name}: {value} is not finite; nothing was added")
    return value


def _step_seed(seed: int, step: int) -> int:
    """Independent random streams per (engine seed, step), so that neighbouring seeds do not share samples."""
    return int(np.random.SeedSequence([seed, step]).generate_state(1)[0])
