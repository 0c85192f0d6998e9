"""The ask/tell engine: suggest() proposes setpoints, observe() takes a measured objective."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import structlog
import torch
from botorch.models import SingleTaskGP
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter
from torch import Tensor, nn
from torch.quasirandom import SobolEngine

from service.cancel import CancelCheck, Cancelled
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
)
from service.engine.likelihood import NOISE
from service.engine.outcome import ConstraintModel, OutcomeModel
from service.engine.policies import FixedWeight, PriorQuality, WeightPolicy
from service.engine.state import EngineState
from service.problem import Observation, Problem, finite

_log = structlog.get_logger(__name__)


class RepeatSettings(BaseModel):
    """When a suggestion may be a setting already measured: once a setting has `most` evaluations
    (see Engine._new_enough), the acquisition's best end elsewhere is taken instead, unless the fitted
    noise variance (standardized outcome units) is at least `noise`: noise std a tenth of the
    outcomes' spread, where another measurement of one setting still tells something. Without it, a
    run whose GP is sure of its incumbent measures it again and again: the ideal prior's runs up to 17
    times in 33 evaluations (imperfect-priors), 4 of 30 constant-prior runs on fel73 up to 45 times
    on a flat non-lasing region, at fitted noise variances of 1e-4 and 0.006."""

    model_config = ConfigDict(frozen=True)

    most: int = Field(2, ge=1, description="evaluations of a setting after which noise must allow another")
    noise: float = Field(0.01, ge=0, description="fitted noise variance (standardized) from which repeats are allowed")


class EngineSettings(BaseModel):
    """The engine's budgets and speed trade-offs: fit and optimizer settings, threads, prior-optimum
    starts, and from when the hyperparameters may lag one evaluation behind."""

    model_config = ConfigDict(frozen=True)

    fit: FitSettings = FitSettings()
    optimizer: OptimizerSettings = OptimizerSettings()
    # torch intra-op threads while suggest() runs (None: the process's setting). The engine's tensors
    # are small, so more threads only add synchronization; on a loaded 2-core box, 2 threads made
    # suggest() 10-25x slower than 1 (measured with the former benchmarks/engine_speed.py).
    threads: int | None = Field(1, gt=0)
    # Start the acquisition search also from the prior's own optima (projected into the step's box), so
    # a good prior's optimum is found even where raw samples miss it. With a poor prior this makes the
    # search greedier towards the prior's (wrong) optima: a departure from the paper, which has no such
    # starts; benchmarks compare both.
    prior_optimum_starts: bool = True
    # From this many evaluations on (None: never), hyperparameters one evaluation behind: with n
    # evaluations the GP conditions on all n, with hyperparameters fitted on the first n − 1, so a host
    # fits them while the machine measures the n-th point (fit_ahead) and the fit leaves the step;
    # fitted ahead or not, the suggestion depends on the data alone. Without a prior's weight, not from
    # the start: lagged at every n, constant-prior runs trended worse (9-D injector, 40 paired runs,
    # step 20: 171 -> 210 um, p = 0.063; python -m benchmarks.speed.fit_ahead). From 100 on, one point
    # moves the hyperparameters least and the fit costs most (d = 73: 0.1 s at n = 400, 0.8 s at n = 900).
    lagged_fit_from: int | None = Field(100, ge=1)
    # While the prior carries weight (w > 0), lag from this many evaluations on (None: as without one):
    # the mean then does much of the GP's work. With the shipped injector prior, suggest() took 0.29 s
    # instead of 0.33 and best-seen was level: 40 paired runs, median 84 -> 87 / 74 -> 71 um at steps
    # 10 / 20, Wilcoxon p = 0.54 / 0.52 (python -m benchmarks.speed.fit_ahead --priors shipped
    # --ahead-from 10; lagged at every n, too, it was no worse). Not from the first fit: on a few points
    # one more moves the hyperparameters most (a 2-D perfect prior: lengthscales 0.86 -> 2.6 and 2.0
    # from n = 2 to 3, and the lagged step there went astray).
    lagged_fit_with_prior_from: int | None = Field(10, ge=1)
    repeats: RepeatSettings = RepeatSettings()


class Engine:
    """NN-prior Bayesian optimization over a `Problem`, one point at a time.

    With constraints (`problem.constraints`), each has a GP of its own, with its own prior mean
    (`constraint_priors`: name → module in physical units, as `prior`) and weight policy
    (`constraint_weights`); the acquisition is weighted by the probability of feasibility
    (service.engine.constrained) and the best seen counts only feasible observations.
    """

    def __init__(
        self,
        problem: Problem | Mapping[str, Any],
        prior: nn.Module | None = None,
        weight: WeightPolicy | Mapping[str, Any] = FixedWeight(),
        acquisition: Acquisition | Mapping[str, Any] = LogEI(),
        seed: int = 0,
        settings: EngineSettings = EngineSettings(),
        constraint_priors: Mapping[str, nn.Module | None] | None = None,
        constraint_weights: Mapping[str, WeightPolicy | Mapping[str, Any]] | None = None,
    ):
        self.problem = Problem.model_validate(problem)
        names = [c.name for c in self.problem.constraints]
        for what, given in (("constraint_priors", constraint_priors), ("constraint_weights", constraint_weights)):
            unknown = sorted(set(given or {}) - set(names))
            if unknown:
                raise ValueError(f"{what}: {unknown} are not constraints of the problem ({names})")
        policy, weights = TypeAdapter(WeightPolicy), constraint_weights or {}
        self._constraints = [
            ConstraintModel(c, self.problem, policy.validate_python(weights.get(c.name, FixedWeight())))
            for c in self.problem.constraints
        ]
        objective = self.problem.objective
        self._objective = OutcomeModel(objective.name, self.problem, policy.validate_python(weight), objective.sign)
        self.acquisition: Acquisition = TypeAdapter(Acquisition).validate_python(acquisition)
        self.seed = seed
        self.settings = settings
        self._free = self.problem.free
        self._bounds = torch.tensor(self.problem.free_bounds(), dtype=torch.float64)
        self._cube = UnitCube(self._bounds)
        self._x: list[Tensor] = []  # every variable, physical units
        self._prior_optima: Tensor | None = None  # the prior's own maxima within the bounds: found once per prior
        self._prior_optima_key: tuple[str, ...] = ()  # the constraint priors they were made feasible for
        self._spreads: list[float] | None = None  # the priors' spreads, the units of `_seed_score`
        self._fitted_on = 0  # evaluations the hyperparameters were fitted on (0: never; see _fit_target)
        self._acq_s = 0.0
        self.set_prior(prior, constraint_priors or {})

    @classmethod
    def from_evaluations(
        cls,
        problem: Problem | Mapping[str, Any],
        evaluations: Sequence[Observation],
        hyperparameters: Mapping[str, Tensor] | None = None,
        constraint_hyperparameters: Mapping[str, Mapping[str, Tensor]] | None = None,
        **kwargs: Any,
    ) -> Engine:
        """An engine holding `evaluations` ((x, y) or (x, y, constraint values)), fitted once; with
        `hyperparameters` (from another engine's `.hyperparameters`, and `constraint_hyperparameters`
        from its `.constraint_hyperparameters`) it is not refitted, and so has exactly that engine's posterior."""
        engine = cls(problem, **kwargs)
        for e in evaluations:
            engine.observe(e[0], e[1], e[2] if len(e) > 2 else None)
        if hyperparameters is not None:
            engine._objective.load(dict(hyperparameters))
        for c in engine._constraints:
            if constraint_hyperparameters and c.name in constraint_hyperparameters:
                c.load(dict(constraint_hyperparameters[c.name]))
        if hyperparameters is not None and all(c.hyperparameters is not None for c in engine._constraints):
            engine._fitted_on = len(engine._x)  # every GP has its hyperparameters: nothing to fit
        if engine._x:
            with _threads(engine.settings.threads):
                engine._fitted()
                engine._constraint_models()
        return engine

    # --- tell -------------------------------------------------------------------------------------

    def observe(self, x: Mapping[str, float], y: float, constraints: Mapping[str, float] | None = None) -> None:
        """Add one evaluation: `x` maps every free variable's name to its value (physical units; fixed
        variables may be left out), `y` is the measured objective in its own units and direction,
        `constraints` the measured value of each of the problem's constraints (name → value).

        Raises ValueError, and adds nothing, if y or a constraint value is not finite, a constraint is
        missing, or x is outside the bounds.
        """
        point = torch.tensor(self.problem.point(x, what="x"), dtype=torch.float64)
        value = finite(y, f"objective {self.problem.objective.name}")
        given = dict(constraints or {})
        unknown = sorted(set(given) - {c.name for c in self._constraints})
        missing = [c.name for c in self._constraints if c.name not in given]
        if unknown or missing:
            raise ValueError(f"constraints: {f'unknown {unknown}' if unknown else f'missing {missing}'}; "
                             f"the problem has {[c.name for c in self._constraints]}")
        values = {c.name: finite(given[c.name], f"constraint {c.name}") for c in self._constraints}
        self._x.append(point)
        self._objective.add(point, value)
        for c in self._constraints:
            c.add(point, values[c.name])
        prediction = self._objective.predictions[-1] if self._objective.prior else None
        _log.debug("observe", n=len(self._x), y=value, prior=prediction)

    def set_prior(
        self, module: nn.Module | None, constraint_priors: Mapping[str, nn.Module | None] | None = None
    ) -> None:
        """Use `module` as the prior mean from now on (None: constant prior), e.g. after a recalibration;
        `constraint_priors` (name → module or None) replace those constraints' priors too."""
        self._objective.set_prior(module, self._x)
        self._prior_optima, self._spreads = None, None
        self._fitted_on = 0  # a new mean: the next fit is on every evaluation
        for c in self._constraints:
            if constraint_priors is not None and c.name in constraint_priors:
                c.set_prior(constraint_priors[c.name], self._x)

    # --- ask --------------------------------------------------------------------------------------

    def suggest(
        self, current: Mapping[str, float] | None = None, cancelled: CancelCheck | None = None
    ) -> dict[str, float]:
        """The next setpoints: {name: value} of every variable, in problem order and physical units,
        inside bounds ∩ the max-travel box (so a guard with the same variables accepts the write).

        The box is centred on `current` (where the machine is, {name: value}, may lie outside the
        bounds by up to one max_travel) if given, else on the last evaluated point; with neither it
        is the bounds. Fits the hyperparameters if they are behind the data (see
        EngineSettings.lagged_fit_from and lagged_fit_with_prior_from), unless fit_ahead() did so since
        the last observe().

        `cancelled` (e.g. an ABORT event's is_set) is asked at every step of the fit and every
        evaluation of the acquisition: once it is true, suggest() raises service.cancel.Cancelled
        within milliseconds, and the engine is as it was before the call (ready for the next one).
        """
        box = self._box(current)
        seed = _step_seed(self.seed, len(self._x))
        w = self.prior_weight
        with _threads(self.settings.threads):
            if not self._x:
                self._objective.fit_result = FitResult(True, "no data to fit", 0.0)
            model = self._fitted(cancelled=cancelled) if self._x else None
            constraint_models = self._constraint_models(cancelled=cancelled) if self._x else []
            t0 = time.perf_counter()
            # BoTorch draws restart points from the global RNG: seed it per step, and leave the caller's alone.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                x_free = self._maximize(model, constraint_models, box, w, seed, cancelled)
            self._acq_s = time.perf_counter() - t0
        _log.debug("suggest", n=len(self._x), w=w, fit_s=self._objective.fit_result.seconds, acq_s=self._acq_s)
        return self.problem.as_dict(self._fill(x_free).tolist())

    def fit_ahead(self, cancelled: CancelCheck | None = None) -> bool:
        """Fit the hyperparameters on every evaluation so far, for the next suggest(): what a host does
        while the machine measures the point just suggested, so that the fit leaves the step (where the
        fit lags, see EngineSettings.lagged_fit_from, that suggest() then has them; else it refits with
        the new point).
        Returns False, nothing changed, with no evaluation yet or if `cancelled` said so first."""
        if not self._x or self._fitted_on >= len(self._x):
            return bool(self._x)
        try:
            with _threads(self.settings.threads):
                self._fit_first(len(self._x), cancelled)
        except Cancelled:
            return False
        return True

    def _maximize(
        self, model: SingleTaskGP | None, constraint_models: list[SingleTaskGP], box: Tensor, w: float, seed: int,
        cancelled: CancelCheck | None,
    ) -> Tensor:
        seeds = torch.empty(0, len(self._free), dtype=torch.float64)
        if self._objective.prior is not None and w > 0 and self.settings.prior_optimum_starts:
            seeds = inside(self._optima_of_prior(cancelled), box)  # projected into this step's max-travel box
        if model is not None:
            gp, ys = _fast(model), self._objective.signed()
            if constraint_models:
                stacked = closed_form.Stacked((gp, *(_fast(m) for m in constraint_models)))
                bounds = {i + 1: c.bound() for i, c in enumerate(self._constraints)}
                acq = self.acquisition.build_constrained(stacked, self._best_feasible(), ys, bounds)
            else:
                acq = self.acquisition.build(gp, best_f=max(ys))
            return maximize(acq, box, self._cube, seeds, self._optimizer(w), seed, cancelled, self._new_enough())
        if self._objective.prior is not None and len(seeds):
            # no data: the posterior is the prior, its optimum the best guess
            with torch.no_grad():
                return seeds[self._seed_score(seeds).argmax()]
        u = SobolEngine(len(self._free), scramble=True, seed=seed).draw(1, dtype=torch.float64)[0]
        return inside(box[0] + u * (box[1] - box[0]), box)

    def _new_enough(self) -> Callable[[Tensor], Tensor] | None:
        """Which candidates (free variables, physical `k x d_free`) have fewer than `settings.repeats.most`
        evaluations within twice their `setting_tolerance`; None while the fitted noise allows repeats (see
        RepeatSettings). Twice: settings within tolerance of one setting lie within twice of each other,
        so however a run's evaluations are grouped into settings, none has more than `most`."""
        repeats = self.settings.repeats
        noise = (self._objective.hyperparameters or {}).get(NOISE)
        if noise is not None and float(noise.reshape(-1)[0]) >= repeats.noise:
            return None
        measured = torch.stack(self._x)[:, self._free]
        free = [self.problem.variables[i] for i in self._free]

        def allowed(candidates: Tensor) -> Tensor:
            tolerance = torch.tensor(
                [[v.setting_tolerance(float(c)) for v, c in zip(free, row)] for row in candidates], dtype=torch.float64
            )
            near = (measured.unsqueeze(0) - candidates.unsqueeze(1)).abs() <= 2 * tolerance.unsqueeze(1)
            ok = near.all(-1).sum(-1) < repeats.most
            if not ok.all():
                _log.info("repeats refused", n=len(self._x), refused=int((~ok).sum()), of=len(ok))
            return ok

        return allowed

    def _optimizer(self, w: float) -> OptimizerSettings:
        """The acquisition's budget: its tolerance no finer than the prior's arithmetic while it carries weight."""
        optimizer, prior = self.settings.optimizer, self._objective.prior
        if prior is not None and w > 0 and prior.resolution >= torch.finfo(torch.float32).eps:
            return optimizer.model_copy(update={"ftol": max(optimizer.ftol, optimizer.float32_prior_ftol)})
        return optimizer

    def _optima_of_prior(self, cancelled: CancelCheck | None = None) -> Tensor:
        """The prior's local maxima within the bounds. They depend on the prior and the bounds alone
        (not on the data, the weight or the box), so they are searched once per prior, seeded by the
        engine's seed: an engine rebuilt from the same evaluations finds the same ones."""
        assert self._objective.prior is not None
        key = tuple(c.name for c in self._weighted_constraint_priors())
        if self._prior_optima is None or key != self._prior_optima_key:
            self._prior_optima_key, self._spreads = key, None
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed)
                self._prior_optima = prior_optima(
                    self._seed_score, self._bounds, self._cube, self.settings.optimizer, self.seed, cancelled
                )
        return self._prior_optima

    def _seed_score(self, x_free: Tensor) -> Tensor:
        """What the prior's own optima maximize: the objective prior's maximand, less a steep penalty
        where a constraint prior (of weight > 0) predicts a violation, so that they are the prior's
        *feasible* optima. Units: the objective's spread over the bounds; the penalty starts a twentieth
        of a constraint's spread inside its limit, so that the optima keep a margin."""
        assert self._objective.prior is not None
        score = self._objective.prior.maximand(x_free)
        priors = self._weighted_constraint_priors()
        if not priors:
            return score
        if self._spreads is None:
            self._spreads = self._prior_spreads(priors)
        spreads = self._spreads
        score = score / spreads[0]
        for c, spread in zip(priors, spreads[1:]):
            assert c.prior is not None
            value, limit = c.prior.maximand(x_free), c.constraint.limit
            margin = (value - limit if c.constraint.below is not None else limit - value) / spread + 0.05
            score = score - 100.0 * torch.relu(margin)
        return score

    def _weighted_constraint_priors(self) -> list[ConstraintModel]:
        return [c for c in self._constraints if c.prior is not None and c.prior_weight > 0]

    def _prior_spreads(self, priors: list[ConstraintModel]) -> list[float]:
        """The objective prior's and each constraint prior's std over fixed Sobol points in the bounds."""
        assert self._objective.prior is not None
        u = SobolEngine(len(self._free), scramble=True, seed=self.seed).draw(512, dtype=torch.float64)
        x = self._cube.from_unit(u)
        with torch.no_grad():
            stds = [float(self._objective.prior.maximand(x).std())]
            stds += [float(c.prior.maximand(x).std()) for c in priors if c.prior is not None]
        return [s if s > 0 and math.isfinite(s) else 1.0 for s in stds]

    # --- inspect ----------------------------------------------------------------------------------

    @property
    def prior(self) -> nn.Module | None:
        """The objective's prior module as given; None with the constant prior."""
        return self._objective.prior.module if self._objective.prior else None

    @property
    def quality(self) -> PriorQuality:
        """The prior's track record on every evaluation so far (no r or MAE with the constant prior)."""
        return self._objective.quality

    @property
    def prior_weight(self) -> float:
        """w in the mean of the GP on every evaluation so far (the next suggestion's); 0 with the constant prior."""
        return self._objective.prior_weight

    @property
    def weight(self) -> WeightPolicy:
        """The objective prior's weight policy."""
        return self._objective.weight

    @property
    def model(self) -> SingleTaskGP | None:
        """The GP on the evaluations so far (fitted now if they changed); None without data."""
        return self._fitted() if self._x else None

    @property
    def hyperparameters(self) -> Hyperparameters | None:
        """The last successfully fitted hyperparameters (what the next fit starts from)."""
        return self._objective.hyperparameters

    @property
    def constraint_hyperparameters(self) -> dict[str, Hyperparameters]:
        """Each constraint model's last successfully fitted hyperparameters."""
        return {c.name: h for c in self._constraints if (h := c.hyperparameters) is not None}

    @property
    def evaluations(self) -> list[tuple[dict[str, float], float]]:
        """(x, y) per evaluation: every variable by name, the objective as measured; no constraint values."""
        return [(self.problem.as_dict(x.tolist()), y) for x, y in zip(self._x, self._objective.values)]

    def feasible(self) -> list[bool]:
        """Per observation: whether every constraint held."""
        return [all(c.constraint.held(c.values[i]) for c in self._constraints) for i in range(len(self._x))]

    @property
    def state(self) -> EngineState:
        """Where the engine stands now (see EngineState); the best observation is the best feasible one."""
        quality = self.quality
        feasible = self.feasible()
        internal = [y if ok else -math.inf for y, ok in zip(self._objective.signed(), feasible)]
        best = int(np.argmax(internal)) if any(feasible) else None
        return EngineState(
            step=quality.step,
            n_observations=len(self._x),
            prior_r=quality.r,
            prior_mae=quality.mae,
            prior_w=self.prior_weight,
            fit_ok=self._objective.fit_result.ok,
            fit_message=self._objective.fit_result.message,
            fit_s=self._objective.fit_result.seconds,
            fitted_on=self._fitted_on,
            acq_s=self._acq_s,
            best_x=self.problem.as_dict(self._x[best].tolist()) if best is not None else None,
            best_y=self._objective.values[best] if best is not None else None,
            n_feasible=sum(feasible),
            constraints=[c.state() for c in self._constraints],
        )

    def prior_prediction(self, x: Mapping[str, float]) -> float | None:
        """The prior's objective at x (bounds checked), or None with the constant prior."""
        if self._objective.prior is None:
            return None
        point = torch.tensor(self.problem.point(x, what="x"), dtype=torch.float64)
        return float(self._objective.predict_prior(point.unsqueeze(0))[0])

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

    def _fitted(self, cancelled: CancelCheck | None = None) -> SingleTaskGP:
        """The GP on every evaluation, its hyperparameters fitted first if they are behind (`_fit_target`)."""
        if not self._objective.built:
            self._catch_up(cancelled)
        return self._objective.fitted(self._free_x(len(self._x)), self._bounds)

    def _constraint_models(self, cancelled: CancelCheck | None = None) -> list[SingleTaskGP]:
        if not self._constraints:
            return []
        self._catch_up(cancelled)
        x = self._free_x(len(self._x))
        return [c.fitted(x, self._bounds) for c in self._constraints]

    def _fit_target(self) -> int:
        """How many evaluations the hyperparameters should be fitted on: all, or with a lagged fit all
        but the latest, once there was a first fit."""
        n, settings = len(self._x), self.settings
        lag_from = settings.lagged_fit_with_prior_from if self.prior_weight > 0 else None
        lagged = any(k is not None and n >= k for k in (settings.lagged_fit_from, lag_from))
        return max(self._fitted_on, n - 1) if lagged and self._fitted_on > 0 else n

    def _catch_up(self, cancelled: CancelCheck | None) -> None:
        target = self._fit_target()
        if self._fitted_on < target:
            self._fit_first(target, cancelled)

    def _fit_first(self, k: int, cancelled: CancelCheck | None) -> None:
        """Fit the objective's and every constraint's hyperparameters on the first k evaluations, all
        or none: a cancelled fit adopts nothing, so the next one starts from the same place."""
        x = self._free_x(k)
        outcomes = [self._objective, *self._constraints]
        fits = [o.fit(x, self._bounds, self.settings.fit, cancelled) for o in outcomes]
        on_all = k == len(self._x)  # then the fitted GPs are the GPs on every evaluation: kept, not rebuilt
        self._fitted_on = k
        for o, (fit, hyper, model) in zip(outcomes, fits):
            o.adopt(fit, hyper, model if on_all else None)

    def _free_x(self, k: int) -> Tensor:
        """The first k evaluations' free variables, `k x d_free`."""
        return torch.stack(self._x[:k])[:, self._free]

    def _best_feasible(self) -> float | None:
        """The best feasible observation, to be maximized (sign applied); None while none is feasible."""
        ys = [y for y, ok in zip(self._objective.signed(), self.feasible()) if ok]
        return max(ys) if ys else None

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


def _fast(model: SingleTaskGP) -> Any:
    return closed_form.ClosedFormGP(model) if closed_form.supports(model) else model


def _step_seed(seed: int, step: int) -> int:
    """Independent random streams per (engine seed, step), so that neighbouring seeds do not share samples."""
    return int(np.random.SeedSequence([seed, step]).generate_state(1)[0])
