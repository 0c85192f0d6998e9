"""A run: which setpoints to tune, what to measure, which prior to use, and how to end.

Loaded from YAML and validated with pydantic, so a mistake is reported by field before anything is
written to the machine. Unknown keys are errors (a typo must not silently fall back to a default).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from service.engine.choices import Acquisition, LogEI
from service.engine.policies import FixedWeight, LearnedWeight, WeightPolicy
from service.errors import ConfigError
from service.machine import image
from service.naming import PVA, split_protocol
from service.problem import MAX_COUNT, Constraint, Objective, Problem, Variable


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


CalibrationTerm = Literal["input_offsets", "input_scales", "output_offsets", "output_scales"]


class PriorConfig(_Strict):
    """The prior mean: a model of the machine, how its inputs and outputs map to the run, and its weight."""

    model: str | None = Field(None, description="shipped model name or model YAML path; None: constant prior")
    trust: bool = Field(False, description="allow a pickled lume-torch model (runs code from the file)")
    calibration: str | None = Field(None, description="calibration file fitted for this model")
    outputs: dict[str, str] | None = Field(
        None, description="expression name → model output (default: objective.pvs, without their protocol)")
    constants: dict[str, float] = Field(default_factory=dict, description="model inputs that are not variables")
    # learned: the policy that kept graded priors level with or ahead of the constant prior
    # (benchmarks/results/prior-study); the paper's fixed, linear and correlation policies stay available
    weight: WeightPolicy = Field(default_factory=LearnedWeight, description="how much the prior counts: fixed, "
                                 "linear flattening, correlation-adaptive, or learned with the GP (the default)")
    optimum_starts: bool = Field(
        True, description="start the acquisition search also from the prior's own optima (off: raw samples "
                          "only; better for a poor prior in many dimensions, see fel73.yaml)")
    recalibrate_every: int | None = Field(
        None, ge=1, le=MAX_COUNT, description="refit the calibration every k evaluations"
    )
    recalibrate_terms: tuple[CalibrationTerm, ...] = Field(
        ("input_offsets",), min_length=1,
        description="what the refit fits: input_offsets/input_scales of the tuned variables, "
                    "output_offsets/output_scales of the objective's model outputs")
    recalibrate_l2: float = Field(10.0, ge=0.0, description="the refit's pull towards no change (a run has few points)")


class ConstraintPrior(_Strict):
    """A constraint model's prior mean: outputs of the run's prior model (prior.model, through its
    calibration), combined by the constraint's own expression, with a weight policy of its own."""

    output: str | None = Field(None, description="the model output that predicts the constraint's pv")
    outputs: dict[str, str] | None = Field(None, description="expression name → model output (pvs form)")
    weight: WeightPolicy = Field(default_factory=FixedWeight, description="the constraint prior's weight policy")


class ConstraintConfig(Constraint):
    """A run config's constraint: what to measure, its bound, whether it is critical, its prior."""

    prior: ConstraintPrior | None = Field(None, description="None: a constant prior mean")

    @model_validator(mode="after")
    def _prior_matches(self) -> ConstraintConfig:
        p = self.prior
        if p is None:
            return self
        if self.pv is not None:
            if p.output is None or p.outputs is not None:
                raise ValueError("prior: give output (the model output that predicts the pv), not outputs")
        elif p.outputs is None or p.output is not None or set(p.outputs) != set(self.pvs):
            raise ValueError(f"prior.outputs: map each of the expression's names {sorted(self.pvs)} to a model output")
        return self

    @property
    def prior_outputs(self) -> dict[str, str]:
        """Expression name → model output (the single-PV form's name is `value`)."""
        assert self.prior is not None
        return dict(self.prior.outputs) if self.prior.outputs is not None else {"value": self.prior.output or ""}


class InitialConfig(_Strict):
    """Where a new run starts. `from_run` / `from_file`: an earlier run's evaluations on the same variables
    (those inside the current bounds), from Heron's store or from a file Xopt or Badger saved, are the
    engine's data, written nowhere; the run measures the current point, then steps."""

    kind: Literal["current", "random", "fixed", "from_run", "from_file"] = Field(
        "current", description="current: the machine as it stands; random: n points in box (default: the bounds); "
                               "fixed: the points; from_run: an earlier run's evaluations as data; from_file: "
                               "evaluations Xopt or Badger saved, as data")
    n: int = Field(1, ge=1, le=MAX_COUNT, description="random: number of points")
    box: dict[str, tuple[float, float]] | None = Field(None, description="random: per-variable (low, high)")
    points: list[dict[str, float]] = Field(default_factory=list, max_length=MAX_COUNT, description="fixed: the points")
    run: str | None = Field(None, min_length=1, description="from_run: the earlier run's id or unique prefix")
    file: str | None = Field(
        None, min_length=1, description="from_file: Xopt data (.csv; .parquet with heron[export]) or an Xopt dump / "
                                        "Badger run archive (.yaml), relative to the config's folder; its columns "
                                        "are named as the variables, the objective and the constraints")
    seed: int = Field(0, description="random: the points' seed")

    @model_validator(mode="after")
    def _run_given(self) -> InitialConfig:
        if (self.kind == "from_run") != (self.run is not None):
            raise ValueError("give run (an earlier run's id) exactly when kind is from_run")
        if (self.kind == "from_file") != (self.file is not None):
            raise ValueError("give file (saved Xopt or Badger evaluations) exactly when kind is from_file")
        return self


class AbortCondition(_Strict):
    """A reading that ends the run at once (fault, snapshot restored), e.g. the beam lost."""

    channel: str = Field(description="an objective name (e.g. transmission) or a PV")
    below: float | None = Field(None, description="abort when the value falls below this")
    above: float | None = Field(None, description="abort when the value rises above this")

    @model_validator(mode="after")
    def _has_limit(self) -> AbortCondition:
        if self.below is None and self.above is None:
            raise ValueError("give below and/or above")
        return self


class SettleConfig(_Strict):
    """How long to wait for the readbacks after a write, and how often to look."""

    timeout: float = Field(30.0, gt=0, description="seconds for every readback to settle")
    poll: float = Field(0.05, gt=0, description="seconds between readback checks")
    delay: float = Field(0.0, ge=0, le=3600, description="extra wait after settling, before measuring")


class RunConfig(_Strict):
    """One run: the variables, the objective and constraints, the prior, the engine, and the machine's handling."""

    name: str = Field("", description="the config's name (default: its file name)")
    description: str = Field("", description="one line for CONFIGS listings and the store")
    variables: Annotated[list[Variable], Field(min_length=1, max_length=MAX_COUNT, description="the setpoints tuned")]
    objective: Objective = Field(description="what is measured, and its direction")
    prior: PriorConfig = Field(default_factory=PriorConfig, description="the GP's prior mean and its weight")
    acquisition: Acquisition = Field(default_factory=LogEI, description="expected improvement or UCB")
    initial: InitialConfig = Field(default_factory=InitialConfig, description="where a new run starts")
    steps: int = Field(20, ge=0, le=MAX_COUNT, description="optimization steps after the initial points")
    constraints: list[ConstraintConfig] = Field(default_factory=list, max_length=MAX_COUNT,
                                                description="quantities that must stay below or above a limit")
    abort: list[AbortCondition] = Field(default_factory=list, max_length=MAX_COUNT,
                                        description="hard stops: the run faults and restores")
    end_action: Literal["restore", "set_best"] = Field(
        "restore", description="at DONE or STOP: write the snapshot back, or set the best evaluation")
    settle: SettleConfig = Field(default_factory=SettleConfig, description="when a write counts as done")
    restore_timeout: float = Field(600.0, gt=0, description="seconds to keep trying to restore after a fault")
    drive_limits: Literal["refuse", "clip"] = Field(
        "refuse", description="at START, a box leaving a setpoint's drive limits is refused, or clipped to them"
    )
    seed: int = Field(0, description="the engine's seed (its acquisition starts)")

    _source: Path | None = None  # the file it came from: relative model paths are resolved from there
    _problem: Problem  # the variables and the objective, validated together

    @property
    def source(self) -> Path | None:
        """The file the config was read from; None for one made in memory."""
        return self._source

    @property
    def problem(self) -> Problem:
        """The optimization problem the engine sees: variables, objective, constraints."""
        return self._problem

    @model_validator(mode="after")
    def _consistent(self) -> RunConfig:
        self._problem = Problem(
            variables=tuple(self.variables), objective=self.objective, constraints=tuple(self.constraints)
        )
        if self.objective.expression is None:
            raise ValueError("objective.expression: give the expression that makes the objective of its pvs")
        if not self.objective.pvs:
            raise ValueError("objective.pvs: name at least one PV")
        bounds = {v.name: (v.low, v.high) for v in self.variables}
        self._check_initial(bounds)
        self._check_prior_and_constraints(bounds)
        self._check_images()
        return self

    def _check_images(self) -> None:
        """Each image moment named (service.machine.image) parses, and is read over PV Access."""
        named = {"objective.pvs": self.objective.pvs.values(), "abort": (a.channel for a in self.abort),
                 **{f"constraints[{i}]": c.aliases.values() for i, c in enumerate(self.constraints)}}
        for where, channels in named.items():
            for name in channels:
                if not image.is_image(name):
                    continue
                protocol, pv = split_protocol(name)
                if protocol != PVA:
                    raise ValueError(f"{where}: {name}: an image moment is read over PV Access (pva://{pv})")
                try:
                    image.parse(pv)
                except image.ImageNameError as err:
                    raise ValueError(f"{where}: {err}") from None

    def _check_initial(self, bounds: dict[str, tuple[float, float]]) -> None:
        """The initial points and the random box lie within the variables' bounds."""
        if self.initial.kind == "fixed":
            if not self.initial.points:
                raise ValueError("initial.points: give at least one point for kind 'fixed'")
            for i, p in enumerate(self.initial.points):
                _inside(f"initial.points[{i}]", p, bounds, need_all=True)
        if self.initial.kind == "random" and self.initial.box:
            for name, (lo, hi) in self.initial.box.items():
                _inside("initial.box", {name: lo}, bounds)
                _inside("initial.box", {name: hi}, bounds)
                if lo > hi:
                    raise ValueError(f"initial.box: {name} low {lo} > high {hi}")

    def _check_prior_and_constraints(self, bounds: dict[str, tuple[float, float]]) -> None:
        """The prior's outputs are the objective's and its constants no variable; a constraint is not named
        as the objective, and its prior reads a model."""
        if self.prior.outputs is not None and set(self.prior.outputs) != set(self.objective.pvs):
            raise ValueError(f"prior.outputs must name the objective's names {sorted(self.objective.pvs)}")
        for i, c in enumerate(self.constraints):
            if c.prior is not None and self.prior.model is None:
                raise ValueError(f"constraints[{i}].prior: needs prior.model, the model whose outputs it reads")
            if c.name == self.objective.name:
                raise ValueError(f"constraints[{i}].name: {c.name!r} is the objective's name")
        overlap = set(self.prior.constants) & set(bounds)
        if overlap:
            raise ValueError(f"prior.constants: {sorted(overlap)} are variables")

    def beside(self, name: str) -> Path:
        """A file the config names: a relative path is relative to the config file's folder (else to the
        working directory)."""
        path = Path(name)
        return path if path.is_absolute() or self._source is None else self._source.parent / path

    @property
    def prior_outputs(self) -> dict[str, str]:
        """Expression name → model output: prior.outputs, else each objective PV by its name without its
        protocol (a model knows `X`, whether the run reads it as `X` or `pva://X`)."""
        return dict(self.prior.outputs or {k: split_protocol(pv)[1] for k, pv in self.objective.pvs.items()})

    @property
    def setpoints(self) -> list[str]:
        """The variables' setpoint PVs, in config order."""
        return [v.setpoint_pv for v in self.variables]

    def clamped(self, point: Mapping[str, float]) -> dict[str, float]:
        """`point` moved into the bounds, variable by variable (the nearest point of the box)."""
        return {v.name: min(max(point[v.name], v.low), v.high) for v in self.variables}

    def initial_points(self, current: Mapping[str, float]) -> list[dict[str, float]]:
        """The initial points of a new run, `current` being where the machine is.

        `current` means where the machine is, moved into the bounds where it lies outside them (the run
        ramps in by max_travel, dry run too).
        """
        ini = self.initial
        if ini.kind in ("current", "from_run", "from_file"):
            return [self.clamped(current)]
        if ini.kind == "fixed":
            return [dict(p) for p in ini.points]
        return self.problem.random_points(ini.n, ini.seed, ini.box)

    @classmethod
    def from_yaml(cls, path: str | Path) -> RunConfig:
        """Load and validate; raise ConfigError with the file and every bad field named."""
        path = Path(path)
        try:
            data = read_yaml(path)
        except ConfigError as err:
            raise ConfigError(f"{path.name}: {err}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path.name}: expected a mapping of fields, got {type(data).__name__}")
        data.setdefault("name", path.stem)
        try:
            cfg = cls.model_validate(data)
        except ValidationError as err:
            raise ConfigError(f"{path.name}: {describe(err)}") from None
        cfg._source = path.resolve()
        return cfg

    def to_yaml(self) -> str:
        """The config as YAML, every field written (the defaults too), as the store keeps it."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)

    def with_variables(self, variables: list[Variable]) -> RunConfig:
        """The same config with other variables, validated again (the initial points must still fit)."""
        try:
            cfg = RunConfig.model_validate({**self.model_dump(), "variables": [v.model_dump() for v in variables]})
        except ValidationError as err:
            raise ConfigError(describe(err)) from None
        cfg._source = self._source
        return cfg

    def with_paths_resolved(self) -> RunConfig:
        """The same config with prior.model and prior.calibration paths absolute, as stored with a run, so
        that a RESUME finds them wherever the daemon runs (it has no config file to be relative to)."""
        prior = self.prior
        changes = {}
        if prior.model is not None and is_model_path(prior.model):
            changes["model"] = str(self.beside(prior.model).resolve())
        if prior.calibration is not None:
            changes["calibration"] = str(self.beside(prior.calibration).resolve())
        if not changes:
            return self
        cfg = RunConfig.model_validate({**self.model_dump(), "prior": {**prior.model_dump(), **changes}})
        cfg._source = self._source
        return cfg


def is_model_path(name: str) -> bool:
    """Whether prior.model names a model file (else a shipped model's name or sim:NAME)."""
    return Path(name).suffix in (".yaml", ".yml") or "/" in name or "\\" in name


MAX_FILE_BYTES = 4 * 2**20  # a run config, VOCS or routine; a 10k-variable VOCS is about 0.5 MB


def read_yaml(path: Path) -> Any:
    """The data of a YAML (or JSON: YAML is a superset) file; ConfigError with the reason (not the
    file's name) for anything that is not one: unreadable, too large, not UTF-8, nested too deeply."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(f"{size} bytes; a config file is at most {MAX_FILE_BYTES} bytes")
        return yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(str(err)) from None
    except UnicodeDecodeError:
        raise ConfigError("not a UTF-8 text file") from None
    except RecursionError:
        raise ConfigError("nested too deeply") from None


def describe(err: ValidationError) -> str:
    """One line per problem, `field.path: message`, short enough for the MSG PV."""
    parts = []
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"]) or "config"
        parts.append(f"{where}: {e['msg'].removeprefix('Value error, ')}")
    return "; ".join(parts)


def _inside(
    field: str, point: dict[str, float], bounds: dict[str, tuple[float, float]], need_all: bool = False
) -> None:
    unknown = set(point) - set(bounds)
    if unknown:
        raise ValueError(f"{field}: unknown variables {sorted(unknown)}")
    if need_all and set(point) != set(bounds):
        raise ValueError(f"{field}: missing variables {sorted(set(bounds) - set(point))}")
    for name, value in point.items():
        lo, hi = bounds[name]
        if not lo <= value <= hi:
            raise ValueError(f"{field}: {name} = {value} outside its bounds [{lo}, {hi}]")
