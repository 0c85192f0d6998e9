"""The run-control status, declared once: what the runner and the run report, and how each value is served.

Each `RunStatus` field that a PV shows as it is declares that PV beside it (`shown`: its name, kind and
.DESC); service.daemon.server makes the read-only PVs from these declarations and copies the fields into
them, and the per-evaluation ones (those a `Sample` carries too) from each evaluation's sample. The PVs
that take commands, and those with an alarm of their own (STATE, UNRESTORED) or whose text is clipped
(MSG, LAST_REFUSAL), are the server's own. A new status PV is one field here and the report that sets it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from service.daemon.samples import Sample

Kind = Literal["double", "long", "doubles", "strings", "string"]


@dataclass(frozen=True)
class StatusPV:
    """How a status field is served: the PV's name (after the prefix), its kind and its .DESC (at most 40
    characters: caproto serves a longer one as empty), its units; `objective_unit`: in the objective's unit."""

    name: str
    kind: Kind
    doc: str
    units: str = ""
    objective_unit: bool = False


def shown(name: str, kind: Kind, doc: str, default: Any = None, **pv: Any) -> Any:
    """A RunStatus field served as the PV `name` (a list field when `kind` is an array's)."""
    metadata = {"pv": StatusPV(name, kind, doc, **pv)}
    if kind in ("doubles", "strings"):
        return field(default_factory=list, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(slots=True)  # slots: a status update naming no field fails (AttributeError), not in silence
class RunStatus:
    """What the run-control PVs show."""

    state: str = "IDLE"
    msg: str = "idle"
    last_refusal: str = ""  # the latest refused command and why; until the next command
    unrestored: str = ""  # a run that may have left the machine away from its snapshot, until an operator acts
    cmd_seq: int = shown("CMD_SEQ", "long", "accepted commands", 0)
    step: int = shown("STEP", "long", "optimization steps done", 0)
    max_steps: int = shown("MAX_STEPS", "long", "optimization steps of the run", 0)
    eval: int = shown("EVAL", "long", "evaluations done (initial points too)", 0)
    n_eval: int = shown("N_EVAL", "long", "evaluations of the run (initial + steps)", 0)
    obj: float = shown("OBJ", "double", "objective at the last evaluation", math.nan, objective_unit=True)
    obj_best: float = shown("OBJ_BEST", "double", "best objective so far", math.nan, objective_unit=True)
    obj_unit: str = ""
    var_names: list[str] = shown("VAR_NAMES", "strings", "names of the variables")
    var_units: list[str] = shown("VAR_UNITS", "strings", "units of the variables")
    var_values: list[float] = shown("VAR_VALUES", "doubles", "variables at the last evaluation")
    var_best: list[float] = shown("VAR_BEST", "doubles", "variables at the best evaluation")
    var_initial: list[float] = shown("VAR_INITIAL", "doubles", "variables at the start (the snapshot)")
    var_low: list[float] = shown("VAR_LOW", "doubles", "lower bounds of the variables")
    var_high: list[float] = shown("VAR_HIGH", "doubles", "upper bounds of the variables")
    prior_w: float = shown("PRIOR_W", "double", "prior weight of the next suggestion", math.nan)
    prior_r: float = shown("PRIOR_R", "double", "Pearson r, prior vs measurements", math.nan)
    prior_mae: float = shown("PRIOR_MAE", "double", "mean abs(measurement - prior)", math.nan, objective_unit=True)
    step_time: float = shown("STEP_TIME", "double", "engine time of the last suggestion", math.nan, units="s")
    run_id: str = shown("RUN_ID", "string", "the run's id in the store", "")
    dry_run: bool = False
    # the run's constraints, in config order: each at the last evaluation (NaN: not finite), its limit (below
    # or above: see the config), the evaluations on which it did not hold, its model's prior weight
    con_names: list[str] = shown("CON_NAMES", "strings", "the run's constraints")
    con_values: list[float] = shown("CON_VALUES", "doubles", "constraints at the last evaluation")
    con_limits: list[float] = shown("CON_LIMITS", "doubles", "each constraint's limit")
    con_violations: list[float] = shown("CON_VIOLATIONS", "doubles", "evaluations violating each constraint")
    con_prior_w: list[float] = shown("CON_PRIOR_W", "doubles", "each constraint model's prior weight")
    violations: int = shown("VIOLATIONS", "long", "evaluations violating any constraint", 0)
    samples: tuple[Sample, ...] = ()  # this run's evaluations since it (re)started, oldest first


SHOWN: dict[str, StatusPV] = {f.name: f.metadata["pv"] for f in fields(RunStatus) if "pv" in f.metadata}
# Written once per evaluation from the run's samples (the status field of the same name otherwise)
PER_EVALUATION = tuple(f.name for f in fields(Sample) if f.name in SHOWN)
