"""What a run tunes and measures, in the spirit of Xopt's VOCS: variables, an objective, the problem.

One `Variable` type serves the run config, the engine, the guard and the run loop: the engine reads
its bounds and travel limit, the guard enforces the same bounds and the same travel check, the
machine layer settles on its tolerances. Nothing here imports torch or EPICS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from models.bounded import Bounded
from service.expression import Expression, ExpressionError
from service.naming import default_readback

# The most of anything a config counts (evaluations, shots, retries, points): every count is bounded,
# so that no config can make the daemon allocate or loop without end.
MAX_COUNT = 10_000

# Two setpoints of a variable are one setting when they differ by no more than its settle tolerance or
# this fraction of its range, whichever is larger: the machine cannot tell them apart.
SAME_SETTING = 1e-3


class Variable(Bounded):
    """One setpoint a run may move: inside [low, high] (finite), at most `max_travel` per write.

    A variable with low == high (`fixed`) is held at that value: it is part of every suggestion and of
    the prior's input, but not a dimension of the GP or of the acquisition.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str = Field(min_length=1, description="the variable's name: the prior model's input of that name")
    setpoint: str | None = Field(None, description="setpoint PV (default: the name)")
    readback: str | None = Field(None, description="readback PV (default: by SLAC naming from the setpoint)")
    max_travel: float | None = Field(None, gt=0, description="largest change per write (None: any)")
    atol: float = Field(0.0, ge=0, description="settled when |sp − rb| ≤ max(atol, rtol·|sp|)")
    rtol: float = Field(1e-3, ge=0, description="relative settle tolerance (see atol)")

    @property
    def setpoint_pv(self) -> str:
        """The PV written: `setpoint`, else the variable's name."""
        return self.setpoint or self.name

    @property
    def readback_pv(self) -> str:
        """The PV read back: `readback`, else the setpoint's by SLAC naming (service.naming)."""
        return self.readback or default_readback(self.setpoint_pv)

    def settled(self, setpoint: float, readback: float) -> bool:
        """Whether `readback` has reached `setpoint`: |sp − rb| ≤ max(atol, rtol·|sp|)."""
        return abs(setpoint - readback) <= self.settle_tolerance(setpoint)

    def settle_tolerance(self, setpoint: float) -> float:
        """How far a readback may lie from `setpoint` and be settled: max(atol, rtol·|sp|)."""
        return max(self.atol, self.rtol * abs(setpoint))

    def setting_tolerance(self, value: float) -> float:
        """How far from `value` a setpoint is still the same setting (see SAME_SETTING)."""
        return max(self.settle_tolerance(value), SAME_SETTING * (self.high - self.low))

    def within_travel(self, old: float, new: float) -> bool:
        """Whether one write may go from `old` to `new` (the guard's check, in floating point)."""
        return self.max_travel is None or abs(new - old) <= self.max_travel

    def reach(self, anchor: float) -> tuple[float, float]:
        """Where one write from `anchor` may go: bounds ∩ [anchor − max_travel, anchor + max_travel].

        Each end passes `within_travel` in floating point. Raises ValueError if the box is empty
        (the anchor is more than one travel outside the bounds).
        """
        if self.max_travel is None:
            return self.low, self.high
        low, high = (
            max(self.low, self._step(anchor, -self.max_travel)),
            min(self.high, self._step(anchor, self.max_travel)),
        )
        if low > high:
            raise ValueError(
                f"variable {self.name} = {anchor} is more than its max_travel {self.max_travel} "
                f"outside its bounds [{self.low}, {self.high}]"
            )
        return low, high

    def _step(self, anchor: float, step: float) -> float:
        x = anchor + step
        while not self.within_travel(anchor, x):
            x = math.nextafter(x, anchor)  # rounding put it a hair too far
        return x


class Objective(BaseModel):
    """The measured quantity and its direction; for the daemon also how to measure it.

    The engine reads only `name` and `direction`. `pvs` maps the expression's names to PVs, and the
    expression combines one sample of them into the objective.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("objective", min_length=1, description="the objective's name in the store and exports")
    unit: str = Field("", description="the objective's unit, e.g. mm (shown as EGU of the OBJ PVs)")
    direction: Literal["minimize", "maximize"] = Field("minimize", description="minimize or maximize")
    pvs: dict[str, str] = Field(default_factory=dict, description="expression name → PV, e.g. sx: OTRS:IN20:571:XRMS")
    expression: str | None = Field(None, description="the objective over the names in pvs (None: the one PV)")
    shots: int = Field(1, ge=1, le=MAX_COUNT, description="samples averaged per evaluation")
    shot_interval: float = Field(0.0, ge=0, le=3600, description="seconds between samples")
    max_retries: int = Field(3, ge=0, le=MAX_COUNT, description="unusable samples in a row before a fault")

    @model_validator(mode="after")
    def _parses(self) -> Objective:
        if self.expression is not None:
            try:
                Expression(self.expression, self.pvs)
            except ExpressionError as err:
                raise ValueError(str(err)) from None
        return self

    @property
    def sign(self) -> float:
        """+1 or -1, so that `sign * y` is to be maximized (BoTorch maximizes)."""
        return 1.0 if self.direction == "maximize" else -1.0

    def better(self, a: float, b: float | None) -> bool:
        """Whether `a` beats `b` (None: nothing yet)."""
        return b is None or self.sign * a > self.sign * b


class Constraint(BaseModel):
    """A measured quantity that must stay below (or above) a limit while the objective is optimized.

    Measured as one PV (`pv`) or as an expression over PVs (`pvs` + `expression`, the objective's safe
    evaluator), on the shot means of the objective's measurement. `below: X` holds when the value is
    < X, `above: X` when it is > X (Xopt's LESS_THAN / GREATER_THAN). A `critical` violation ends the
    run with its end action, as an abort condition does. The engine reads `name` and the bound.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, description="unique, not the objective's name")
    pv: str | None = Field(None, description="the PV measured (or give pvs and expression)")
    pvs: dict[str, str] = Field(default_factory=dict, description="expression name → PV")
    expression: str | None = Field(None, description="the constraint over the names in pvs")
    below: float | None = Field(None, allow_inf_nan=False, description="holds while the value is < below")
    above: float | None = Field(None, allow_inf_nan=False, description="holds while the value is > above")
    critical: bool = Field(False, description="a violation ends the run with its end action")

    @model_validator(mode="after")
    def _consistent(self) -> Constraint:
        if (self.below is None) == (self.above is None):
            raise ValueError("give exactly one of below and above")
        if self.pv is not None and (self.pvs or self.expression is not None):
            raise ValueError("give pv, or pvs and expression, not both")
        if self.pv is None:
            if not self.pvs or self.expression is None:
                raise ValueError("give pv, or pvs and expression")
            try:
                Expression(self.expression, self.pvs)
            except ExpressionError as err:
                raise ValueError(f"expression: {err}") from None
        return self

    @property
    def limit(self) -> float:
        """The bound: `below`, else `above`."""
        return self.below if self.below is not None else self.above  # type: ignore[return-value]

    @property
    def aliases(self) -> dict[str, str]:
        """Expression name → PV; the single-PV form is the expression `value`."""
        return dict(self.pvs) if self.pv is None else {"value": self.pv}

    @property
    def source(self) -> str:
        """The expression evaluated over `aliases` (`value` for the single-PV form)."""
        return self.expression if self.pv is None else "value"  # type: ignore[return-value]

    def held(self, value: float | None) -> bool:
        """Whether `value` satisfies the bound (a missing or non-finite value never does)."""
        if value is None or not math.isfinite(value):
            return False
        return value < self.below if self.below is not None else value > self.limit

    def violation(self, value: float) -> float:
        """How far `value` lies on the wrong side of the limit (≤ 0: held or on it), in its units."""
        return value - self.limit if self.below is not None else self.limit - value

    def describe(self, value: float | None) -> str:
        """The constraint at `value` in words, e.g. `sx = 12.3 (must stay below 15)` (None: not measured)."""
        side = f"below {self.below:g}" if self.below is not None else f"above {self.above:g}"
        shown = "not measured" if value is None else f"{value:.6g}"
        return f"{self.name} = {shown} (must stay {side})"


# One stored evaluation as an engine is rebuilt from it: (x, y), or (x, y, constraint values by name)
Observation = tuple[Mapping[str, float], float] | tuple[Mapping[str, float], float, Mapping[str, float]]


class Problem(BaseModel):
    """Variables, an objective and constraints: what the engine optimizes and the guard protects."""

    model_config = ConfigDict(frozen=True)

    variables: tuple[Variable, ...] = Field(min_length=1)
    objective: Objective
    constraints: tuple[Constraint, ...] = ()

    @model_validator(mode="after")
    def _consistent(self) -> Problem:
        for what, names in (("names", self.names), ("setpoints", [v.setpoint_pv for v in self.variables])):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            if duplicates:
                raise ValueError(f"variables: duplicate {what} {duplicates}")
        names = [c.name for c in self.constraints]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"constraints: duplicate names {duplicates}")
        if not self.free:
            raise ValueError("variables: all are fixed (low == high); at least one must be free to optimize")
        return self

    @property
    def names(self) -> list[str]:
        """The variables' names, in problem order."""
        return [v.name for v in self.variables]

    @property
    def free(self) -> list[int]:
        """Indices of the variables the optimizer moves."""
        return [i for i, v in enumerate(self.variables) if not v.fixed]

    def free_bounds(self) -> list[list[float]]:
        """[[lows], [highs]] of the free variables: `2 × d_free`."""
        free = [self.variables[i] for i in self.free]
        return [[v.low for v in free], [v.high for v in free]]

    def held(self) -> list[float]:
        """Every variable's value as a template: fixed ones at their value, free ones NaN."""
        return [v.low if v.fixed else math.nan for v in self.variables]

    def point(self, values: Mapping[str, float], *, what: str = "x") -> list[float]:
        """A validated point of the problem, in problem order.

        Every free variable must be given, finite and within its bounds. Fixed variables may be left
        out; if given they must equal their held value, since the GP does not model them.
        """
        self._known(values, what)
        out = []
        for v in self.variables:
            if v.fixed:
                if v.name in values and not _same(float(values[v.name]), v.low):
                    raise ValueError(f"{what}: variable {v.name} is held fixed at {v.low}; got {values[v.name]}")
                out.append(v.low)
                continue
            value = _finite(values, v, what)
            if not v.low <= value <= v.high:
                raise ValueError(f"{what}: variable {v.name} = {value} lies outside its bounds [{v.low}, {v.high}]")
            out.append(value)
        return out

    def anchor(self, values: Mapping[str, float], *, what: str = "current") -> list[float]:
        """Where the machine is: finite values of the free variables (maybe out of bounds; fixed ones ignored)."""
        self._known(values, what)
        return [_finite(values, self.variables[i], what) for i in self.free]

    def as_dict(self, x: Sequence[float]) -> dict[str, float]:
        """A point given in problem order (every variable, fixed ones too) as {name: value}."""
        return {v.name: float(value) for v, value in zip(self.variables, x, strict=True)}

    def random_points(
        self, n: int, seed: int, box: Mapping[str, tuple[float, float]] | None = None
    ) -> list[dict[str, float]]:
        """`n` uniform random points in the bounds (or in `box` where it names a variable), seeded."""
        rng = np.random.default_rng(seed)
        ranges = {v.name: (box or {}).get(v.name, (v.low, v.high)) for v in self.variables}
        return [{name: float(rng.uniform(lo, hi)) for name, (lo, hi) in ranges.items()} for _ in range(n)]

    def _known(self, values: Mapping[str, float], what: str) -> None:
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise ValueError(f"{what}: unknown variables {unknown}; the problem has {self.names}")


def finite(value: object, label: str) -> float:
    """`value` as a finite float, else ValueError "`label` = value is not a number" (or "is not finite")."""
    if isinstance(value, bool):
        raise ValueError(f"{label} = {value!r} is not a number")
    try:
        number = float(value)  # type: ignore[arg-type]  # anything float() takes; what it refuses is the error
    except (TypeError, ValueError):
        raise ValueError(f"{label} = {value!r} is not a number") from None
    if not math.isfinite(number):
        raise ValueError(f"{label} = {number} is not finite")
    return number


def _finite(values: Mapping[str, float], v: Variable, what: str) -> float:
    if v.name not in values:
        raise ValueError(f"{what}: variable {v.name} is missing")
    return finite(values[v.name], f"{what}: variable {v.name}")


def _same(value: float, held: float) -> bool:
    # A round trip through a config file or the store may change the last bits, not more.
    return math.isclose(value, held, rel_tol=1e-9, abs_tol=1e-12 * max(1.0, abs(held)))
