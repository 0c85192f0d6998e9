"""Xopt VOCS, Xopt configs and Badger routines into Heron run configs, and run configs back into each.

Pure functions: no files, no prompts of their own, no Channel Access.

An Xopt VOCS names a problem (variables with ranges, objectives, constraints, constants,
observables); a Badger routine wraps one with an environment, a generator and initial points.
Neither says which PV a variable is written to and read back from, how far one write may move it,
which PVs make up the objective, units or tolerances. An `ImportMapping` supplies those; what it
does not, an `ask(question, default)` callback supplies (the CLI prompts on a terminal), and what
neither does takes a stated default. Every default taken, and everything of the file that Heron
does not carry, is appended to `notes` for the caller to print.

Constraints come out in the run-config shape `constraints: [{name, pv, below: X}]` or
`{name, pv, above: X}`: `below: X` means the measured value must stay below X (Xopt's
`[LESS_THAN, X]`), `above: X` that it must stay above X (`[GREATER_THAN, X]`). A run-config
constraint has exactly one bound, so Xopt's `[BOUNDS, lo, hi]` on output `t` becomes two, `t_above`
(above lo) and `t_below` (below hi), both measured on t's PV. Badger's critical constraints become
`critical: true` (a violation ends the run and restores, where Badger paused).

The way out: `config_to_vocs`, `config_to_xopt` and `config_to_badger` write what each format holds,
and `config_to_mapping` the rest, so that importing the file with that map gives back the same run
config (`round_trip` says where it would not; with no map, what the file alone loses).
"""

from __future__ import annotations

import keyword
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.config import RunConfig, describe, is_model_path
from service.errors import ConfigError
from service.expression import FUNCTIONS
from service.naming import default_readback
from service.problem import MAX_COUNT

# (question, default or None) → the answer as typed; "" takes the default.
Ask = Callable[[str, str | None], str]

DEFAULT_MAX_TRAVEL = 0.1  # of each variable's range per write, when nothing else says
_VOCS_KEYS = ("variables", "objectives", "constraints", "constants", "observables")
_LONGHAND_OBJECTIVES = {"MinimizeObjective": "MINIMIZE", "MaximizeObjective": "MAXIMIZE", "ExploreObjective": "EXPLORE"}
# Badger/Xopt generators with a Heron acquisition of the same meaning (BoTorch's beta convention in both).
_ACQUISITION = {"expected_improvement": "ei", "upper_confidence_bound": "ucb"}


class InterchangeError(ConfigError):
    """A file that cannot be translated; the message names the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VariableMap(_Strict):
    """What the map says of one variable: its PVs, unit, range, tolerances and max travel."""

    setpoint: str | None = Field(None, description="setpoint PV (default or null: the variable's name)")
    readback: str | None = Field(None, description="readback PV (default or null: Heron's naming from the setpoint)")
    unit: str | None = None
    low: float | None = Field(None, description="overrides the file's range, or gives one it lacks")
    high: float | None = None
    atol: float | None = Field(None, ge=0)
    rtol: float | None = Field(None, ge=0)
    max_travel: float | None = Field(None, gt=0, description="absolute largest change per write; null: no limit")


class ObjectiveMap(_Strict):
    """What the map says of the objective: which of the file's, and its PVs and expression."""

    name: str | None = Field(None, description="which of the file's objectives, when it has several")
    pvs: dict[str, str] | None = Field(None, description="expression name → PV (default: {name: outputs[name]})")
    expression: str | None = None


class ImportMapping(_Strict):
    """What an Xopt or Badger file lacks. Every field is optional; the module docstring says what fills gaps."""

    name: str | None = None
    variables: dict[str, VariableMap] = Field(
        default_factory=dict, description="by name; when it names every variable, its order is the run's"
    )
    outputs: dict[str, str] = Field(
        default_factory=dict, description="objective/constraint name → PV (default: the name)"
    )
    constraints: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="constraint name → the run-config constraint's fields a VOCS cannot hold (pv, or pvs and "
                    "expression; critical; prior); the bound stays the file's",
    )
    objective: ObjectiveMap = Field(default_factory=ObjectiveMap)
    max_travel: float = Field(
        DEFAULT_MAX_TRAVEL, gt=0, le=1, description="largest change per write, fraction of the range"
    )
    travel_order: Literal["check", "as_written"] = Field(
        "check", description="check: refuse a max_travel_distances list whose pairing Xopt.yaml() may have "
                             "scrambled; as_written: pair it with the variables in the file's order, as Xopt 3 does")
    config: dict[str, Any] = Field(default_factory=dict, description="run-config fields set as given, last")


def load_mapping(data: Mapping[str, Any] | None) -> ImportMapping:
    """Validate a mapping file's contents; errors name the field."""
    try:
        return ImportMapping.model_validate(dict(data or {}))
    except ValidationError as err:
        raise InterchangeError(f"map: {describe(err)}") from None


@dataclass
class _Problem:
    """A VOCS in one normal form, whichever shape it came in."""

    variables: dict[str, tuple[float, float] | None] = field(default_factory=dict)  # None: no range given
    objectives: dict[str, str] = field(default_factory=dict)  # name → minimize | maximize
    constraints: dict[str, dict[str, float]] = field(default_factory=dict)  # name → {below: x} / {above: x} / both
    constants: dict[str, Any] = field(default_factory=dict)
    observables: list[str] = field(default_factory=list)


# --- reading the shapes ------------------------------------------------------------------------


def detect_format(data: Any) -> str:
    """'vocs' (a VOCS or an Xopt config holding one) or 'badger' (a routine), from the file's shape."""
    if not isinstance(data, Mapping):
        raise InterchangeError(f"expected a mapping of fields, got {type(data).__name__}")
    if "environment" in data or "env" in data or isinstance(data.get("variables"), list):
        return "badger"
    if isinstance(data.get("variables"), Mapping) or _xopt_vocs(data) is not None:
        return "vocs"
    raise InterchangeError(
        "cannot tell the format: expected an Xopt VOCS (variables: {name: [low, high]}, objectives: {name: MINIMIZE}), "
        "an Xopt config with a vocs: section, or a Badger routine (environment, generator, vocs); give --format"
    )


def _xopt_vocs(data: Mapping[str, Any]) -> tuple[str, Any] | None:
    """An Xopt config's VOCS: under generator (Xopt 3) or at the top (Xopt 2); None for a bare VOCS."""
    generator = data.get("generator")
    if isinstance(generator, Mapping) and isinstance(generator.get("vocs"), Mapping):
        return "generator.vocs", generator["vocs"]
    if "vocs" in data:
        return "vocs", data["vocs"]
    return None


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InterchangeError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _name(value: Any, where: str) -> str:
    """A name that becomes a PV or a config key: printable, so that no file it is written to changes shape."""
    name = str(value)
    if not name or not name.isprintable():
        raise InterchangeError(f"{where}: {name!r} is not a name (empty, or holding control characters)")
    return name


def _at_most(items: Any, where: str) -> None:
    if len(items) > MAX_COUNT:
        raise InterchangeError(f"{where}: {len(items)} given, at most {MAX_COUNT}")


def _bounds(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise InterchangeError(f"{where}: expected [low, high], got {value!r}")
    low, high = _number(value[0], where), _number(value[1], where)
    if low > high:
        raise InterchangeError(f"{where}: low {low} > high {high}")
    return low, high


def _variable(name: str, value: Any, where: str) -> tuple[float, float] | None:
    """[low, high], or Xopt's longhand {type: ContinuousVariable, domain: [low, high]}; None when no range."""
    if value is None:
        return None
    if isinstance(value, Mapping):
        kind = value.get("type", "ContinuousVariable")
        if kind != "ContinuousVariable":
            raise InterchangeError(f"{where}: {kind} is not supported; Heron tunes continuous setpoints")
        if "domain" not in value:
            raise InterchangeError(f"{where}: a ContinuousVariable needs domain: [low, high]")
        return _bounds(value["domain"], f"{where}.domain")
    if isinstance(value, str):
        raise InterchangeError(f"{where}: {value!r} is not supported; give [low, high]")
    return _bounds(value, where)


def _direction(value: Any, where: str) -> str:
    """MINIMIZE / MAXIMIZE (any case, or a one-item list as Badger's tables hold them) or the longhand types."""
    if isinstance(value, list) and len(value) == 1:
        value = value[0]
    if isinstance(value, Mapping):
        kind = str(value.get("type"))
        value = _LONGHAND_OBJECTIVES.get(kind, kind)
    rule = str(value).upper()
    if rule in ("MINIMIZE", "MAXIMIZE"):
        return rule.lower()
    if rule == "EXPLORE":
        raise InterchangeError(f"{where}: EXPLORE has no Heron equivalent; Heron minimizes or maximizes one objective")
    raise InterchangeError(f"{where}: expected MINIMIZE or MAXIMIZE, got {value!r}")


def _constraint(value: Any, where: str) -> dict[str, float]:
    """[LESS_THAN, x] / [GREATER_THAN, x] / [BOUNDS, lo, hi], or the longhand constraint types."""
    if isinstance(value, Mapping):
        kind = value.get("type")
        if kind == "LessThanConstraint":
            return {"below": _number(value.get("value"), f"{where}.value")}
        if kind == "GreaterThanConstraint":
            return {"above": _number(value.get("value"), f"{where}.value")}
        if kind == "BoundsConstraint":
            lo, hi = _bounds(value.get("range"), f"{where}.range")
            return {"above": lo, "below": hi}
        raise InterchangeError(f"{where}: unknown constraint type {kind!r}")
    if not isinstance(value, (list, tuple)) or not value or not isinstance(value[0], str):
        raise InterchangeError(f"{where}: expected [LESS_THAN, x], [GREATER_THAN, x] or [BOUNDS, low, high]")
    kind, rest = value[0].upper(), list(value[1:])
    if kind == "BOUNDS":
        lo, hi = _bounds(rest[0] if len(rest) == 1 else rest, where)
        return {"above": lo, "below": hi}
    if kind in ("LESS_THAN", "GREATER_THAN") and len(rest) == 1:
        return {"below" if kind == "LESS_THAN" else "above": _number(rest[0], where)}
    raise InterchangeError(f"{where}: expected [LESS_THAN, x], [GREATER_THAN, x] or [BOUNDS, low, high], got {value!r}")


def _names(value: Any, where: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, (Mapping, list)):
        _at_most(value, where)
        return [_name(v, where) for v in value]
    raise InterchangeError(f"{where}: expected a list of names")


def _parse_vocs(vocs: Any, where: str) -> _Problem:
    if not isinstance(vocs, Mapping):
        raise InterchangeError(f"{where}: expected a mapping with variables, objectives, constraints, ...")
    unknown = sorted(set(vocs) - set(_VOCS_KEYS))
    if unknown:
        raise InterchangeError(f"{where}: unknown fields {unknown}; a VOCS has {', '.join(_VOCS_KEYS)}")
    p = where + "." if where else ""
    variables = vocs.get("variables")
    if not isinstance(variables, Mapping) or not variables:
        raise InterchangeError(f"{p}variables: give at least one, as {{name: [low, high]}}")
    problem = _Problem()
    for section in ("variables", "objectives", "constraints", "constants"):
        if not isinstance(vocs.get(section) or {}, Mapping):
            raise InterchangeError(f"{p}{section}: expected a mapping of names")
        _at_most(vocs.get(section) or {}, f"{p}{section}")
        for n in vocs.get(section) or {}:
            _name(n, f"{p}{section}")
    for n, v in variables.items():
        if v is None:
            raise InterchangeError(f"{p}variables.{n}: expected [low, high], got None")
        problem.variables[str(n)] = _variable(str(n), v, f"{p}variables.{n}")
    problem.objectives = {
        str(n): _direction(v, f"{p}objectives.{n}") for n, v in (vocs.get("objectives") or {}).items()
    }
    problem.constraints = {
        str(n): _constraint(v, f"{p}constraints.{n}") for n, v in (vocs.get("constraints") or {}).items()
    }
    problem.constants = {
        str(n): (v.get("value") if isinstance(v, Mapping) else v) for n, v in (vocs.get("constants") or {}).items()
    }
    problem.observables = _names(vocs.get("observables"), f"{p}observables")
    return problem


def _single_key(item: Any, where: str) -> tuple[str, Any]:
    """Badger's list entries: `name` or `{name: value}`."""
    if isinstance(item, str):
        return _name(item, where), None
    if isinstance(item, Mapping) and len(item) == 1:
        ((name, value),) = item.items()
        return _name(name, where), value
    raise InterchangeError(f"{where}: expected a name or {{name: value}}, got {item!r}")


def _parse_badger_lists(data: Mapping[str, Any], where: str, notes: list[str]) -> _Problem:
    """Badger's routine-config lists: variables `- name` or `- name: [low, high]`, objectives, constraints."""
    p = where + "." if where else ""
    if not isinstance(data.get("variables"), list) or not data["variables"]:
        raise InterchangeError(f"{p}variables: give at least one, as a list of names or {{name: [low, high]}}")
    for section in ("variables", "objectives", "constraints"):
        _at_most(data.get(section) or [], f"{p}{section}")
    problem = _Problem()
    for i, item in enumerate(data["variables"]):
        name, value = _single_key(item, f"{p}variables[{i}]")
        problem.variables[name] = _variable(name, value, f"{p}variables[{i}].{name}")
    for i, item in enumerate(data.get("objectives") or []):
        name, value = _single_key(item, f"{p}objectives[{i}]")
        if value is None:
            notes.append(f"objectives[{i}]: {name} has no rule; taken as MINIMIZE")
            value = "MINIMIZE"
        problem.objectives[name] = _direction(value, f"{p}objectives[{i}].{name}")
    for i, item in enumerate(data.get("constraints") or []):
        name, value = _single_key(item, f"{p}constraints[{i}]")
        problem.constraints[name] = _constraint(value, f"{p}constraints[{i}].{name}")
    problem.observables = _names(data.get("states") or data.get("observables"), f"{p}observables")
    return problem


# --- building the run config -------------------------------------------------------------------


def _short(x: float) -> float:
    """A limit to 6 significant digits, rounded down so that it never allows more than computed."""
    if x <= 0:
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - 5)
    return float(f"{math.floor(x / scale * (1 + 1e-12)) * scale:.6g}")


def _alias(name: str) -> str:
    """An expression name for an output name (PVs have colons; expressions need identifiers)."""
    alias = re.sub(r"\W", "_", name)
    if not alias or alias[0].isdigit() or keyword.iskeyword(alias) or alias in FUNCTIONS:
        alias = "_" + alias
    return alias


@dataclass
class _Extras:
    """What the wrapper (Xopt config or Badger routine) adds to the VOCS."""

    name: str | None = None
    description: str = ""
    generator: Any = None  # a name or {name: ..., settings}
    evaluations: int | None = None  # Xopt's max_evaluations: every evaluation, the initial ones included
    initial: dict[str, Any] | None = None
    critical: list[str] = field(default_factory=list)  # constraints that abort the run when violated
    formulas: set[str] = field(default_factory=set)  # Badger's formula outputs: no PV of that name


class _Builder:
    def __init__(
        self, problem: _Problem, mapping: ImportMapping, ask: Ask | None, notes: list[str], formulas: set[str]
    ):
        self.problem, self.mapping, self.ask, self.notes, self.formulas = problem, mapping, ask, notes, formulas
        for section, known in (
            ("variables", problem.variables),
            ("outputs", {**problem.objectives, **problem.constraints}),
            ("constraints", problem.constraints),
        ):
            extra = sorted(set(getattr(mapping, section)) - set(known))
            if extra:
                raise InterchangeError(f"map: {section}.{extra[0]}: not in the file (it names {', '.join(known)})")

    def _get(self, where: str, question: str, default: str | None, note: str | None) -> str:
        """Ask when there is someone to ask; else the default, noted; else refuse."""
        if self.ask is not None:
            answer = self.ask(question, default).strip()
            if answer:
                return answer
        if default is None:
            raise InterchangeError(f"{where}: missing; give it in the map ({where})")
        if note and self.ask is None:
            self.notes.append(note)
        return default

    def _get_number(self, where: str, question: str, default: float | None, note: str | None) -> float:
        text = self._get(where, question, None if default is None else f"{default:g}", note)
        try:
            return float(text)
        except ValueError:
            raise InterchangeError(f"{where}: expected a number, got {text!r}") from None

    def variables(self, travel: dict[str, float] | None) -> list[dict[str, Any]]:
        m = self.mapping
        names = list(m.variables) if set(m.variables) == set(self.problem.variables) else list(self.problem.variables)
        fraction = m.max_travel
        by_fraction = travel is None and any(
            "max_travel" not in m.variables.get(n, VariableMap()).model_fields_set for n in self.problem.variables
        )
        if by_fraction and "max_travel" not in m.model_fields_set:
            fraction = self._get_number(
                "max_travel", "largest change per write, as a fraction of each range", DEFAULT_MAX_TRAVEL, None
            )
            if not 0 < fraction <= 1:
                raise InterchangeError(f"max_travel: {fraction:g} is not a fraction in (0, 1]")
        out: list[dict[str, Any]] = []
        defaulted: list[str] = []  # the variables whose PVs and unit the map does not give: how they were named
        for name in names:
            out.append(self._variable(name, fraction, travel, defaulted))
        if defaulted:
            self.notes.append(
                "PVs not in the map: setpoint = the variable's name, readback by Heron's naming "
                "(…:BCTRL→…:BACT, _PDES→_S_PV, _ADES→_S_AV, else _RBV), unit '': " + "; ".join(defaulted)
            )
        if by_fraction:
            how = "given" if "max_travel" in m.model_fields_set else "asked" if self.ask else "the default"
            self.notes.append(
                f"max_travel: {fraction:g} × each variable's range per write ({how}) where the map "
                "gives no variables.NAME.max_travel"
            )
        if not all(m.variables.get(n, VariableMap()).atol is not None for n in self.problem.variables):
            self.notes.append(
                "tolerances: atol 0, rtol 1e-3 (Heron's defaults: settled when |sp − rb| ≤ "
                "max(atol, rtol·|sp|)) where the map gives no variables.NAME.atol/rtol"
            )
        return out


    def _range(self, name: str) -> tuple[float, float]:
        """The variable's range: the map's, else the file's, else asked (an error when nobody can be asked)."""
        rng, where = self.problem.variables[name], f"variables.{name}"
        vm = self.mapping.variables.get(name, VariableMap())
        low = vm.low if vm.low is not None else rng[0] if rng else None
        high = vm.high if vm.high is not None else rng[1] if rng else None
        if rng and (low, high) != rng:
            self.notes.append(
                f"{where}: range [{low:g}, {high:g}] from the map (the file says [{rng[0]:g}, {rng[1]:g}])"
            )
        if (low is None or high is None) and self.ask is None:
            raise InterchangeError(f"{where}: the file gives no range; give {where}.low and {where}.high in the map")
        if low is None:
            low = self._get_number(f"{where}.low", f"{name}: low (the file gives no range)", None, None)
        if high is None:
            high = self._get_number(f"{where}.high", f"{name}: high", None, None)
        if low > high:
            raise InterchangeError(f"{where}: low {low:g} > high {high:g}")
        return low, high

    def _variable(self, name: str, fraction: float, travel: dict[str, float] | None,
                  defaulted: list[str]) -> dict[str, Any]:
        """One variable of the run config: its PVs, unit, range, tolerances and max travel; how its PVs
        were named goes to `defaulted` when the map does not give them all and nobody was asked."""
        vm, where = self.mapping.variables.get(name, VariableMap()), f"variables.{name}"
        low, high = self._range(name)
        # null in the map: the run config leaves it out too (the name, Heron's naming)
        named = {k for k in ("setpoint", "readback") if k in vm.model_fields_set}
        setpoint = vm.setpoint or (name if "setpoint" in named else None) or self._get(
            f"{where}.setpoint", f"{name}: setpoint PV", name, None
        )
        readback = vm.readback or (default_readback(setpoint) if "readback" in named else None) or self._get(
            f"{where}.readback", f"{name}: readback PV", default_readback(setpoint), None
        )
        unit = vm.unit if vm.unit is not None else self._get(f"{where}.unit", f"{name}: unit", "", None)
        v: dict[str, Any] = {"name": name}
        v |= {k: pv for k, pv in (("setpoint", setpoint), ("readback", readback))
              if not (k in named and getattr(vm, k) is None)}
        v |= {"unit": unit, "low": low, "high": high}
        v.update({k: getattr(vm, k) for k in ("atol", "rtol") if getattr(vm, k) is not None})
        if "max_travel" in vm.model_fields_set:
            if vm.max_travel is not None:
                v["max_travel"] = vm.max_travel
            else:
                self.notes.append(f"{where}: no max_travel (the map says null): one write may move it across the range")
        elif travel is not None:
            v["max_travel"] = _short(travel[name] * (high - low))
            self.notes.append(
                f"{where}: max_travel {v['max_travel']:g} = the generator's max_travel_distances "
                f"{travel[name]:g} × range"
            )
        elif high > low:
            v["max_travel"] = _short(fraction * (high - low))
        if self.ask is None and not (len(named) == 2 and vm.unit is not None):
            defaulted.append(f"{name} → sp {setpoint}, rb {readback}")
        return v
    def output_pv(self, name: str, what: str) -> str:
        if name in self.mapping.outputs:
            return self.mapping.outputs[name]
        if name in self.formulas:
            raise InterchangeError(
                f"outputs.{name}: the {what} {name} is a Badger formula, not a PV; give its PV in "
                f"the map (outputs.{name}), or objective.pvs and objective.expression"
            )
        return self._get(
            f"outputs.{name}",
            f"{what} {name}: PV",
            name,
            f"outputs.{name}: the {what} is read from PV {name} (its name)",
        )

    def objective(self) -> dict[str, Any]:
        objectives, om = self.problem.objectives, self.mapping.objective
        if not objectives:
            raise InterchangeError("objectives: none given; Heron optimizes one objective")
        chosen = om.name
        if chosen is not None and chosen not in objectives:
            raise InterchangeError(f"objective.name: {chosen!r} is not one of the file's objectives {list(objectives)}")
        if chosen is None and len(objectives) > 1:
            if self.ask is None:
                raise InterchangeError(
                    f"objectives: Heron optimizes one objective and the file has {len(objectives)} "
                    f"({', '.join(objectives)}); pick one with --objective NAME or objective.name"
                )
            chosen = self._get(
                "objective.name", f"which objective ({', '.join(objectives)})", next(iter(objectives)), None
            )
            if chosen not in objectives:
                raise InterchangeError(f"objective.name: {chosen!r} is not one of {list(objectives)}")
        chosen = chosen or next(iter(objectives))
        dropped = [n for n in objectives if n != chosen]
        if dropped:
            self.notes.append(
                f"objectives: {chosen} is optimized; {', '.join(dropped)} dropped (Heron has one objective)"
            )
        if om.pvs:
            pvs = dict(om.pvs)
            if om.expression is None and len(pvs) > 1:
                raise InterchangeError("objective.expression: give it, to combine the pvs " + ", ".join(pvs))
            expression = om.expression or next(iter(pvs))
        else:
            alias = _alias(chosen)
            pvs, expression = {alias: self.output_pv(chosen, "objective")}, om.expression or alias
        return {"name": chosen, "pvs": pvs, "expression": expression, "direction": objectives[chosen]}

    def constraints(self, critical: list[str]) -> list[dict[str, Any]]:
        out = []
        for n, bound in self.problem.constraints.items():
            given = dict(self.mapping.constraints.get(n, {}))
            for key in ("name", "below", "above"):
                if key in given:
                    raise InterchangeError(f"map: constraints.{n}.{key}: the file gives the constraint's {key}")
            if n in critical:
                given["critical"] = True
            if "pvs" not in given and "pv" not in given:
                given = {"pv": self.output_pv(n, "constraint"), **given}
            if len(bound) == 1:
                out.append({"name": n, **given, **bound})
            else:  # BOUNDS: one constraint per side
                out += [{"name": f"{n}_{side}", **given, side: bound[side]} for side in ("above", "below")]
        return out

    def constants(self, prior: Mapping[str, Any]) -> dict[str, float]:
        """Constants are model inputs held fixed; they mean something to Heron only with a prior model."""
        consts = self.problem.constants
        if not consts:
            return {}
        if not prior.get("model"):
            self.notes.append(
                f"constants {sorted(consts)}: dropped: Heron writes only the variables and has no prior "
                "model here to pass them to; set them on the machine, or give config.prior.model in the "
                "map to make them the model's fixed inputs"
            )
            return {}
        numeric = {n: float(v) for n, v in consts.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if len(numeric) < len(consts):
            self.notes.append(f"constants {sorted(set(consts) - set(numeric))}: not numbers, dropped")
        if numeric:
            self.notes.append(
                f"constants {sorted(numeric)}: prior.constants, the prior model's fixed inputs "
                "(a name the model lacks is refused when the run starts); Heron does not write them"
            )
        return numeric


def _acquisition(generator: Any, notes: list[str]) -> dict[str, Any]:
    settings = generator if isinstance(generator, Mapping) else {}
    name = settings.get("name") if settings else generator
    kind = _ACQUISITION.get(str(name))
    if kind is None:
        notes.append(
            f"generator {name!r}: Heron runs Bayesian optimization with expected improvement"
            if name
            else "no generator: Heron runs Bayesian optimization with expected improvement"
        )
        return {"kind": "ei"}
    carried = {"name", "max_travel_distances"} | ({"beta"} if kind == "ucb" else set())
    ignored = sorted(k for k, v in settings.items() if k not in carried and v not in (None, {}, []))
    if ignored:
        notes.append(f"generator {name}: {', '.join(ignored)} not carried over (Heron has its own GP and optimizer)")
    if kind == "ucb":
        return {"kind": "ucb", "beta": _number(settings.get("beta", 2.0), "generator.beta")}
    return {"kind": "ei"}


def _travel(generator: Any, names: list[str], mapping: ImportMapping) -> dict[str, float] | None:
    """Xopt BO generators' max_travel_distances: per variable a fraction of its range, paired by position
    with the variables in the file's order, as Xopt 3 pairs them; None where the map gives every travel."""
    travel = generator.get("max_travel_distances") if isinstance(generator, Mapping) else None
    by_name = {n for n, vm in mapping.variables.items() if "max_travel" in vm.model_fields_set}
    if travel is None or by_name >= set(names):
        return None
    if not isinstance(travel, list) or len(travel) != len(names):
        raise InterchangeError(f"generator.max_travel_distances: expected {len(names)} fractions, one per variable")
    fractions = {n: _number(t, "generator.max_travel_distances") for n, t in zip(names, travel, strict=True)}
    # Xopt.yaml() writes the variables sorted but this list as it was: a saved file may pair them wrongly
    ambiguous = len(names) > 1 and names == sorted(names) and len(set(fractions.values())) > 1
    if ambiguous and mapping.travel_order == "check":
        pairs = [f"{n} {f:g}" for n, f in fractions.items() if n not in by_name]
        shown = ", ".join(pairs[:4]) + (f" and {len(pairs) - 4} more" if len(pairs) > 4 else "")
        raise InterchangeError(
            f"generator.max_travel_distances: Xopt 3 pairs these with the variables by position ({shown}), but "
            "Xopt.yaml() sorts the variables and not this list, so a file it saved may give one magnet's travel "
            "to another; give each travel by name in the map (variables.NAME.max_travel), or travel_order: "
            "as_written if no Xopt or Badger has saved this file"
        )
    return fractions


def _generator(data: Mapping[str, Any]) -> Any:
    """An Xopt config's or a routine's generator (Badger 0.x: algo), without the VOCS Xopt 3 keeps in it."""
    generator = data.get("generator", data.get("algo"))
    return {k: v for k, v in generator.items() if k != "vocs"} if isinstance(generator, Mapping) else generator


def _overlay(cfg: dict[str, Any], overlay: Mapping[str, Any]) -> None:
    """The map's `config:` fields replace the built ones; prior and objective merge one level."""
    for key, value in overlay.items():
        if key in ("variables", "constraints"):
            raise InterchangeError(f"map: config.{key}: set these through the map's variables/outputs")
        if key in ("prior", "objective") and isinstance(value, Mapping) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value


def validate(config: Mapping[str, Any] | RunConfig) -> RunConfig:
    """A run-config dict as the daemon would take it (a RunConfig is one already)."""
    if isinstance(config, RunConfig):
        return config
    if not isinstance(config, Mapping):
        raise InterchangeError(f"expected a run config (a mapping), got {type(config).__name__}")
    try:
        return RunConfig.model_validate(dict(config))
    except ValidationError as err:
        raise InterchangeError(f"the run config is refused: {describe(err)}") from None


def _build(
    problem: _Problem, extras: _Extras, mapping: ImportMapping, ask: Ask | None, notes: list[str]
) -> dict[str, Any]:
    b = _Builder(problem, mapping, ask, notes, extras.formulas)
    cfg: dict[str, Any] = {"name": mapping.name or extras.name or ""}
    if extras.description:
        cfg["description"] = extras.description
    cfg["variables"] = b.variables(_travel(extras.generator, list(problem.variables), mapping))
    cfg["objective"] = b.objective()
    constraints = b.constraints(extras.critical)
    if constraints:
        cfg["constraints"] = constraints
    prior = dict(mapping.config.get("prior") or {})
    constants = b.constants(prior)
    if constants:
        cfg["prior"] = {"constants": constants}
    cfg["acquisition"] = _acquisition(extras.generator, notes)
    if extras.initial is None:
        notes.append("initial: one point, the machine's current setting (the file names none)")
    cfg["initial"] = extras.initial or {"kind": "current"}
    if extras.evaluations is not None:
        first = initial_evaluations(cfg["initial"])
        cfg["steps"] = max(extras.evaluations - first, 0)
        notes.append(f"steps: {cfg['steps']} = max_evaluations {extras.evaluations} − {first} initial "
                     "evaluation(s) (Xopt counts every evaluation, Heron's steps follow the initial points)")
    else:
        if "steps" not in mapping.config:
            notes.append("steps: 20 (Heron's default; set config.steps in the map)")
        cfg["steps"] = 20
    if extras.critical:
        notes.append(
            f"critical constraints {extras.critical}: critical: true (a violation ends the run and restores the "
            "snapshot, where Badger paused)"
        )
    bounds = [n for n, b in problem.constraints.items() if len(b) == 2]
    if bounds:
        notes.append(f"constraints {bounds}: BOUNDS, written as two constraints each (NAME_above, NAME_below)")
    if problem.observables:
        notes.append(
            f"observables {problem.observables}: dropped (Heron records the objective's PVs and abort channels)"
        )
    _overlay(cfg, mapping.config)
    if "prior" in cfg and not cfg["prior"]:
        del cfg["prior"]
    validate(cfg)
    return cfg


# --- the public functions ----------------------------------------------------------------------


def vocs_to_config(
    vocs: Mapping[str, Any],
    mapping: ImportMapping | Mapping[str, Any] | None = None,
    ask: Ask | None = None,
    notes: list[str] | None = None,
) -> dict[str, Any]:
    """A Heron run-config dict from an Xopt VOCS, or from an Xopt config holding one (`generator.vocs` in
    Xopt 3, `vocs` in Xopt 2), whose generator gives the acquisition and max_travel_distances."""
    notes = [] if notes is None else notes
    mapping = mapping if isinstance(mapping, ImportMapping) else load_mapping(mapping)
    if not isinstance(vocs, Mapping):
        raise InterchangeError(f"expected a VOCS (a mapping), got {type(vocs).__name__}")
    if detect_format(vocs) == "badger":  # as a VOCS, its critical constraints and initial points would be lost
        raise InterchangeError("this is a Badger routine (it names an environment); import it as one "
                               "(--format badger, or auto)")
    extras = _Extras()
    inner = _xopt_vocs(vocs)
    if inner is None:
        return _build(_parse_vocs(vocs, ""), extras, mapping, ask, notes)
    where, problem_vocs = inner  # an Xopt config: generator (holding the VOCS in Xopt 3), evaluator, ...
    extras.generator = _generator(vocs)
    extras.evaluations = _max_evaluations(vocs, notes)
    if vocs.get("evaluator"):
        notes.append("evaluator: not used; Heron writes the setpoint PVs and reads the objective's PVs itself")
    if vocs.get("data"):
        notes.append("data: the saved evaluations are not part of the config; seed a run from them with "
                     "initial: {kind: from_file, file: THIS_FILE}")
    return _build(_parse_vocs(problem_vocs, where), extras, mapping, ask, notes)


def _max_evaluations(data: Mapping[str, Any], notes: list[str]) -> int | None:
    """Xopt's evaluation budget: a MaxEvaluationsCondition (Xopt 3) or max_evaluations (Xopt 2)."""
    stop = data.get("stopping_condition") or {}
    evals = data.get("max_evaluations", (data.get("xopt") or {}).get("max_evaluations"))
    if isinstance(stop, Mapping) and stop.get("name") == "MaxEvaluationsCondition":
        evals = stop.get("max_evaluations")
    elif stop:
        notes.append(
            f"stopping_condition {stop.get('name') if isinstance(stop, Mapping) else stop!r}: not carried; "
            "Heron stops after `steps`"
        )
    return None if evals is None else int(_number(evals, "max_evaluations"))


def initial_evaluations(initial: Mapping[str, Any]) -> int:
    """How many evaluations a run config's `initial` makes before its steps (from_run: the current point)."""
    kind = initial.get("kind", "current")
    return len(initial.get("points", [])) if kind == "fixed" else int(initial.get("n", 1)) if kind == "random" else 1


def _initial_points(points: Any, variables: list[str]) -> list[dict[str, float]]:
    """Badger's initial_points: a DataFrame as a dict, {var: [values]} or {var: {row: value}}."""
    if not isinstance(points, Mapping) or not points:
        return []
    unknown = sorted(set(points) - set(variables))
    if unknown:
        raise InterchangeError(f"initial_points: {unknown} are not variables")
    columns = {
        n: list(c.values()) if isinstance(c, Mapping) else list(c) if isinstance(c, list) else [c]
        for n, c in points.items()
    }
    n = {len(c) for c in columns.values()}
    if len(n) != 1:
        raise InterchangeError("initial_points: columns of different lengths")
    return [
        {name: _number(columns[name][i], f"initial_points.{name}[{i}]") for name in columns} for i in range(n.pop())
    ]


def _badger_initial(routine: Mapping[str, Any], variables: list[str], notes: list[str]) -> dict[str, Any] | None:
    actions = routine.get("initial_point_actions") or []
    points = _initial_points(routine.get("initial_points"), variables)
    if actions:
        kinds = [a.get("type") if isinstance(a, Mapping) else a for a in actions]
        if "add_rand" in kinds:
            notes.append(
                "initial_point_actions add_rand: random points near the current setting have no Heron "
                "equivalent; the run starts from the current setting (initial: {kind: random, n, box} draws "
                "from a fixed box instead)"
            )
        if points:
            notes.append(
                f"initial_points: {len(points)} saved points not used; Badger recomputes them from "
                "initial_point_actions at run time"
            )
        return {"kind": "current"}
    if points:
        if set(points[0]) != set(variables):
            raise InterchangeError(f"initial_points: missing variables {sorted(set(variables) - set(points[0]))}")
        return {"kind": "fixed", "points": points}
    return None


_BADGER_NOTES = {
    "relative_to_current": "bounds are taken as saved; Badger recomputed them around the current values at run time",
    "vrange_limit_options": "not used (bounds relative to the current values); the saved bounds are used",
    "vrange_hard_limit": "not used; the bounds and max_travel are the run's limits",
    "formulas": "not translated; give the objective's pvs and expression in the map",
    "constraint_formulas": "not translated",
    "observable_formulas": "not translated",
    "data": "the saved evaluations are not part of the config; seed a run from them with initial: "
            "{kind: from_file, file: THIS_FILE}",
    "script": "not run",
}
# Fields a routine may hold that need no note: read above, or meaningless to Heron.
_BADGER_SILENT = set(
    "id name description vocs generator algo algo_params environment env env_params config variables objectives"
    " constraints states observables initial_points initial_point_actions critical_constraint_names"
    " additional_variables tags badger_version xopt_version creation_ts data_dump_file xopt_dump_file"
    " stopping_condition".split()
)


def badger_to_config(
    routine: Mapping[str, Any],
    mapping: ImportMapping | Mapping[str, Any] | None = None,
    ask: Ask | None = None,
    notes: list[str] | None = None,
) -> dict[str, Any]:
    """A Heron run-config dict from a Badger routine: a saved routine (environment, generator, vocs) or a
    routine config (variables/objectives/constraints as lists, as in Badger's examples)."""
    notes = [] if notes is None else notes
    mapping = mapping if isinstance(mapping, ImportMapping) else load_mapping(mapping)
    if not isinstance(routine, Mapping):
        raise InterchangeError(f"expected a Badger routine (a mapping), got {type(routine).__name__}")
    inner = _xopt_vocs(routine)  # Badger 1.x saves Xopt 3's generator.vocs; its templates, a top-level vocs
    if inner is not None:
        problem = _parse_vocs(inner[1], inner[0])
    elif isinstance(routine.get("config"), Mapping):  # Badger 0.x saved routine: config holds the lists
        problem = _parse_badger_lists(routine["config"], "config", notes)
    else:
        problem = _parse_badger_lists(routine, "", notes)
    env = routine.get("environment") or routine.get("env")
    if env:
        env_name = env.get("name") if isinstance(env, Mapping) else env
        notes.append(f"environment {env_name!r}: not used; Heron talks to the PVs itself")
    for key, why in _BADGER_NOTES.items():
        if routine.get(key):
            notes.append(f"{key}: {why}")
    unknown = sorted(set(routine) - _BADGER_SILENT - set(_BADGER_NOTES))
    if unknown:
        notes.append(f"ignored fields: {', '.join(unknown)}")
    critical = [str(n) for n in routine.get("critical_constraint_names") or []]
    missing = sorted(set(critical) - set(problem.constraints))
    if missing:
        raise InterchangeError(f"critical_constraint_names: {missing} are not constraints")
    extras = _Extras(
        name=routine.get("name"),
        description=routine.get("description") or "",
        generator=_generator(routine),
        initial=_badger_initial(routine, list(problem.variables), notes),
        evaluations=_max_evaluations(routine, notes),
        critical=critical,
        formulas={str(n) for key in ("formulas", "constraint_formulas") for n in (routine.get(key) or {})},
    )
    return _build(problem, extras, mapping, ask, notes)


def config_to_vocs(config: Mapping[str, Any] | RunConfig, notes: list[str] | None = None) -> dict[str, Any]:
    """An Xopt VOCS (shorthand form, which Xopt 2 and 3 both read) from a run-config dict."""
    notes = [] if notes is None else notes
    cfg = validate(config)
    for v in cfg.variables:
        if not v.low < v.high:
            raise InterchangeError(f"variables.{v.name}: low = high = {v.low:g}; an Xopt variable needs low < high")
    constraints: dict[str, list[Any]] = {
        c.name: ["LESS_THAN", c.below] if c.below is not None else ["GREATER_THAN", c.above] for c in cfg.constraints
    }
    derived = [c.name for c in cfg.constraints if c.pv is None]
    if derived:
        notes.append(f"constraints {derived}: expressions over PVs; a VOCS names them only (the map keeps "
                     "their pvs and expressions)")
    names = {v.name for v in cfg.variables} | {cfg.objective.name} | set(constraints)
    observables = [pv for pv in cfg.objective.pvs.values() if pv not in names]
    vocs = {
        "variables": {v.name: [v.low, v.high] for v in cfg.variables},
        "objectives": {cfg.objective.name: cfg.objective.direction.upper()},
        "constraints": constraints,
        "constants": {},  # never the prior's fixed inputs: Xopt and Badger write every VOCS constant
        "observables": observables,
    }
    if observables:
        notes.append(
            f"observables {observables}: the objective's PVs; the objective is {cfg.objective.expression!r} of them"
        )
    if cfg.prior.constants:
        notes.append(
            f"prior.constants {sorted(cfg.prior.constants)}: the prior model's fixed inputs, which Heron never "
            "writes: kept in the map, not as VOCS constants (Xopt and Badger would write them on every evaluation)"
        )
    notes.append(
        "not in a VOCS (kept in the map, see --map-out): setpoint/readback PVs, units, tolerances, "
        "max_travel, the objective's PVs and expression, prior, acquisition, initial points, abort, settle"
    )
    return vocs


def config_to_mapping(config: Mapping[str, Any]) -> dict[str, Any]:
    """The map that, with config_to_vocs's VOCS (or the Xopt config or routine holding it), imports back to
    this run config, field for field."""
    cfg = validate(config)
    dumped = cfg.model_dump(mode="json", exclude_unset=True)
    variables = {
        v.name: {
            "setpoint": v.setpoint,  # None stays None: the variable's name, Heron's readback naming
            "readback": v.readback,
            "unit": v.unit,
            "atol": v.atol,
            "rtol": v.rtol,
            "max_travel": v.max_travel,
        }
        for v in cfg.variables
    }
    rest = {k: v for k, v in dumped.items() if k not in ("name", "variables", "objective", "constraints")}
    objective = {k: v for k, v in dumped["objective"].items() if k not in ("name", "pvs", "expression", "direction")}
    if objective:
        rest["objective"] = objective
    bound = {"name", "below", "above"}  # the VOCS holds these
    constraints = {c["name"]: {k: v for k, v in c.items() if k not in bound} for c in dumped.get("constraints", [])}
    return {
        "name": cfg.name,
        "variables": variables,
        "objective": {"pvs": dict(cfg.objective.pvs), "expression": cfg.objective.expression},
        "constraints": constraints,
        "config": rest,
    }


_GENERATORS = {kind: name for name, kind in _ACQUISITION.items()}


def config_to_xopt(
    config: Mapping[str, Any] | RunConfig, evaluator: str, notes: list[str] | None = None
) -> dict[str, Any]:
    """A whole Xopt 3 config (the generator holding the VOCS, `evaluator` as the evaluator's function, a
    MaxEvaluationsCondition) that `Xopt.from_yaml` loads.

    The variables are written sorted by name, as `Xopt.yaml()` writes them, and max_travel_distances
    (each variable's max_travel as a fraction of its range; 1 where it has none) in the same order, so
    that saving the file again in Xopt keeps each travel with its variable."""
    notes = [] if notes is None else notes
    cfg = validate(config)
    vocs = config_to_vocs(cfg, notes)
    variables = sorted(cfg.variables, key=lambda v: v.name)
    vocs["variables"] = {v.name: vocs["variables"][v.name] for v in variables}
    generator: dict[str, Any] = {"name": _GENERATORS[cfg.acquisition.kind]}
    if cfg.acquisition.kind == "ucb":
        generator["beta"] = cfg.acquisition.beta
    generator["max_travel_distances"] = [
        1.0 if v.max_travel is None else min(v.max_travel / (v.high - v.low), 1.0) for v in variables
    ]
    evaluations = cfg.steps + initial_evaluations(cfg.initial.model_dump())
    return {
        "generator": {**generator, "vocs": vocs},
        "evaluator": {"function": evaluator},
        "stopping_condition": {"name": "MaxEvaluationsCondition", "max_evaluations": evaluations},
    }


def config_to_badger(config: Mapping[str, Any], environment: str, notes: list[str] | None = None) -> dict[str, Any]:
    """A Badger routine that Badger's `Routine(**routine)` accepts, for the environment plugin named
    `environment`: the Xopt config's generator and VOCS, the critical constraints, the initial points
    (fixed points as initial_points; the current setting as Badger's add_curr action)."""
    notes = [] if notes is None else notes
    cfg = validate(config)
    xopt = config_to_xopt(cfg, "", notes)
    generator = dict(xopt["generator"])
    vocs = generator.pop("vocs")
    routine: dict[str, Any] = {
        "name": cfg.name,
        "description": cfg.description,
        "environment": {"name": environment},
        "generator": generator,
        "vocs": vocs,  # where Badger's templates keep it; Routine hands it to the generator
        "stopping_condition": xopt["stopping_condition"],
        "critical_constraint_names": [c.name for c in cfg.constraints if c.critical],
    }
    if cfg.initial.kind == "fixed":
        routine["initial_points"] = {v: [p[v] for p in cfg.initial.points] for v in vocs["variables"]}
    else:
        routine["initial_point_actions"] = [{"type": "add_curr"}]
        if cfg.initial.kind != "current":
            notes.append(f"initial: {cfg.initial.kind} has no Badger equivalent; the routine starts from the "
                         "current setting (add_curr)")
    if routine["critical_constraint_names"]:
        notes.append(f"critical constraints {routine['critical_constraint_names']}: Badger pauses on a violation "
                     "where Heron ends the run and restores")
    return routine


@dataclass(frozen=True)
class Difference:
    """One field that a round trip changed."""

    path: tuple[str, ...]
    was: Any
    now: Any

    def __str__(self) -> str:
        return f"{'.'.join(self.path)}: {self.was!r} → {self.now!r}"


def _differences(a: Any, b: Any, path: tuple[str, ...] = ()) -> list[Difference]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in dict.fromkeys([*a, *b]) for d in _differences(a.get(k), b.get(k), (*path, str(k)))]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, (*path, str(i)))]
    return [] if a == b else [Difference(path, a, b)]


def _by_name(cfg: RunConfig) -> dict[str, Any]:
    """A dumped run config whose variables are keyed by name (so that an order is one difference, not many)."""
    dumped = cfg.model_dump(mode="json")
    for v, variable in zip(dumped["variables"], cfg.variables, strict=True):  # the PVs used, spelled out or not
        v["setpoint"], v["readback"] = variable.setpoint_pv, variable.readback_pv
    dumped["variables"] = {v.pop("name"): v for v in dumped["variables"]}
    dumped["variable order"] = tuple(dumped["variables"])  # a tuple: compared whole
    return dumped


def round_trip(
    config: Mapping[str, Any], exported: Mapping[str, Any], fmt: str, mapping: Mapping[str, Any] | None = None
) -> list[Difference]:
    """What imports back differently from `exported` (the output of config_to_vocs/xopt/badger, format
    `fmt`) with `mapping`: [] when the round trip is the identity. With no mapping, this is what the
    exported file alone cannot hold."""
    convert = badger_to_config if fmt == "badger" else vocs_to_config
    original = validate(config)
    given = {"name": original.name, "travel_order": "as_written", **(mapping or {})}
    try:
        back = validate(convert(exported, given, notes=[]))
    except InterchangeError as err:
        return [Difference(("the file alone",), "", str(err))]
    return _differences(_by_name(original), _by_name(back))


def summary(differences: list[Difference]) -> str:
    """The fields the differences name; a field of many variables once, with a count."""
    fields = [".".join(("variables", "*", *d.path[2:]) if d.path[0] == "variables" else d.path) for d in differences]
    counts = dict.fromkeys(fields, 0)
    for f in fields:
        counts[f] += 1
    return ", ".join(f if n == 1 else f"{f} ({n})" for f, n in counts.items())


def rebase_paths(prior: Mapping[str, Any], source: Path, target: Path) -> dict[str, Any]:
    """prior's model and calibration files, given relative to the folder `source`, relative to `target`."""
    out = dict(prior)
    for key in ("model", "calibration"):
        name = out.get(key)
        if name and (key == "calibration" or is_model_path(name)) and not Path(name).is_absolute():
            out[key] = os.path.relpath(os.path.abspath(source / name), os.path.abspath(target))
    return out
