"""What the engine optimizes: named variables in physical units, and one objective with a direction."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator


class Variable(BaseModel):
    """One setpoint the optimizer may move, within [low, high] and at most `max_step` per step.

    A variable with `fixed` set is held at that value: it is part of every suggestion and of the
    prior's input, but not a dimension of the GP or of the acquisition.
    """

    model_config = ConfigDict(frozen=True, allow_inf_nan=False)

    name: str = Field(min_length=1)
    unit: str = ""
    low: float
    high: float
    max_step: float | None = Field(None, gt=0)
    fixed: float | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "Variable":
        if self.fixed is None and not self.low < self.high:
            raise ValueError(f"variable {self.name}: low {self.low} must be below high {self.high}")
        if self.fixed is not None and not self.low <= self.fixed <= self.high:
            raise ValueError(f"variable {self.name}: fixed value {self.fixed} outside [{self.low}, {self.high}]")
        return self


class Objective(BaseModel):
    model_config = ConfigDict(frozen=True)

    name: str = Field(min_length=1)
    direction: Literal["minimize", "maximize"]

    @property
    def sign(self) -> float:
        """+1 or -1, so that `sign * y` is to be maximized (BoTorch maximizes)."""
        return 1.0 if self.direction == "maximize" else -1.0


class Problem(BaseModel):
    model_config = ConfigDict(frozen=True)

    variables: tuple[Variable, ...] = Field(min_length=1)
    objective: Objective

    @model_validator(mode="after")
    def _names(self) -> "Problem":
        names = [v.name for v in self.variables]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"variables: duplicate names {duplicates}")
        if all(v.fixed is not None for v in self.variables):
            raise ValueError("variables: all are fixed; at least one must be free to optimize")
        return self

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.variables]

    @property
    def free(self) -> list[int]:
        """Indices of the variables the optimizer moves."""
        return [i for i, v in enumerate(self.variables) if v.fixed is None]

    def free_bounds(self) -> torch.Tensor:
        """`2 x d_free` tensor of [low; high] of the free variables."""
        free = [self.variables[i] for i in self.free]
        return torch.tensor([[v.low for v in free], [v.high for v in free]], dtype=torch.float64)

    def held_values(self) -> torch.Tensor:
        """All variables' values as a template: fixed ones at their value, free ones NaN."""
        return torch.tensor([math.nan if v.fixed is None else v.fixed for v in self.variables], dtype=torch.float64)

    def point(self, values: Mapping[str, float], *, what: str = "x") -> torch.Tensor:
        """A validated point of the problem, in problem order.

        Every free variable must be given, finite and within its bounds. Fixed variables may be left
        out; if given they must equal their held value, since the GP does not model them.
        """
        self._known(values, what)
        out = []
        for v in self.variables:
            if v.fixed is not None:
                if v.name in values and not _same(float(values[v.name]), v.fixed, v):
                    raise ValueError(f"{what}: variable {v.name} is held fixed at {v.fixed}; got {values[v.name]}")
                out.append(v.fixed)
                continue
            value = self._finite(values, v, what)
            if not v.low <= value <= v.high:
                raise ValueError(f"{what}: variable {v.name} = {value} lies outside its bounds [{v.low}, {v.high}]")
            out.append(value)
        return torch.tensor(out, dtype=torch.float64)

    def anchor(self, values: Mapping[str, float], *, what: str = "current") -> torch.Tensor:
        """Where the machine is: finite values of the free variables (maybe out of bounds; fixed ones ignored)."""
        self._known(values, what)
        return torch.tensor(
            [self._finite(values, self.variables[i], what) for i in self.free], dtype=torch.float64
        )

    def as_dict(self, x: Sequence[float] | torch.Tensor) -> dict[str, float]:
        return {v.name: float(value) for v, value in zip(self.variables, x, strict=True)}

    def _known(self, values: Mapping[str, float], what: str) -> None:
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise ValueError(f"{what}: unknown variables {unknown}; the problem has {self.names}")

    @staticmethod
    def _finite(values: Mapping[str, float], v: Variable, what: str) -> float:
        if v.name not in values:
            raise ValueError(f"{what}: variable {v.name} is missing")
        try:
            value = float(values[v.name])
        except (TypeError, ValueError):
            raise ValueError(f"{what}: variable {v.name} = {values[v.name]!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{what}: variable {v.name} = {value} is not finite")
        return value


def _same(value: float, held: float, v: Variable) -> bool:
    # A round trip through a config file or the store may change the last bits, not more.
    return math.isclose(value, held, rel_tol=1e-9, abs_tol=1e-12 * max(1.0, v.high - v.low))
