"""Xopt VOCS and Badger routines into Heron run configs and back (service.interchange, `heron config`).

The files below copy the shapes of published examples; each says where it comes from.
"""

from __future__ import annotations

import csv
import math
import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service import site_files
from service.config import RunConfig
from service.interchange import (
    InterchangeError,
    badger_to_config,
    config_to_mapping,
    config_to_vocs,
    detect_format,
    validate,
    vocs_to_config,
)

REPO = Path(__file__).parents[2]
CONFIGS = site_files.CONFIGS

# Xopt's TNK problem: xopt/resources/test_functions/tnk.py (tnk_vocs) in xopt-org/Xopt.
TNK_VOCS = """
variables: {x1: [0, 3.14159], x2: [0, 3.14159]}
objectives: {y1: MINIMIZE, y2: MINIMIZE}
constraints:
  c1: [GREATER_THAN, 0]
  c2: [LESS_THAN, 0.5]
constants: {a: dummy_constant}
"""

# Xopt 3's config with the VOCS under the generator: xopt/tests/test_xopt.py (test_init YAML) in
# xopt-org/Xopt, with a UCB generator and its max_travel_distances (BayesianGenerator's field).
XOPT3_CONFIG = """
xopt_dump_file: null
data: null
evaluator:
  function: xopt.resources.test_functions.tnk.evaluate_TNK
  function_kwargs: {a: 999}
generator:
  name: upper_confidence_bound
  beta: 0.5
  max_travel_distances: [0.25, 0.5]
  vocs:
    variables:
      x1: [0, 3.14159]
      x2: [0, 3.14159]
    objectives: {y1: MINIMIZE}
    constraints:
      c2: [LESS_THAN, 0.5]
    constants: {a: 0}
stopping_condition: {name: MaxEvaluationsCondition, max_evaluations: 12}
"""

# A VOCS as Xopt 3 / gest-api serializes it (VOCS.model_dump), as in Badger's
# src/badger/built_in_templates/sphere_2d.yaml (xopt_version 3.0.1) in xopt-org/Badger.
LONGHAND_VOCS = """
variables:
  x1: {dtype: null, default_value: null, domain: [0, 3.14159], type: ContinuousVariable}
  x2: {dtype: null, default_value: null, domain: [0, 3.14159], type: ContinuousVariable}
objectives:
  y1: {dtype: null, type: MinimizeObjective}
  y2: {dtype: null, type: MinimizeObjective}
constraints:
  c1: {dtype: null, value: 0, type: GreaterThanConstraint}
  c2: {dtype: null, value: 0.5, type: LessThanConstraint}
constants:
  a: {dtype: null, value: dummy_constant, type: Constant}
observables: {}
"""

# Badger's saved routine: docker/on-demand/templates/fel_li21_quads.yaml in xopt-org/Badger.
BADGER_FEL = """
name: FEL LI21 matching quads
description: Maximize FEL pulse energy by tuning the LI21 matching quadrupoles. Bayesian
  optimization (expected improvement).
environment:
  name: lcls_fel_surrogate
  params: {}
generator:
  name: expected_improvement
  turbo_controller: null
  numerical_optimizer: {name: LBFGS, n_restarts: 20, max_iter: 2000, max_time: 5.0}
  max_travel_distances: null
vocs:
  constants: {}
  constraints: {}
  objectives:
    GDET:FEE1:241:ENRC: MAXIMIZE
  observables: []
  variables:
    QUAD:LI21:211:BCTRL: [3.2707419395446777, 7.083395004272461]
    QUAD:LI21:221:BCTRL: [-0.7424343228340149, 0.2432546466588974]
    QUAD:LI21:251:BCTRL: [-0.7296757698059082, 0.25308719277381897]
    QUAD:LI21:271:BCTRL: [-7.801762104034424, -4.287487983703613]
vrange_limit_options: {}
relative_to_current: false
initial_point_actions:
- type: add_curr
- config: {fraction: 0.1, method: 0, n_points: 3}
  type: add_rand
critical_constraint_names: []
additional_variables: []
formulas: {}
constraint_formulas: {}
observable_formulas: {}
vrange_hard_limit: {}
badger_version: ''
xopt_version: ''
"""

# Badger's routine config: examples/bo_inj_surrogate.yaml in SLAC-ML/Badger (the ranges come
# from Badger's environment, so the file has none).
BADGER_INJ_SURROGATE = """
name: Basic BO vs Injector Surrogate
variables:
  - SOL1:solenoid_field_scale
  - SQ01:b1_gradient
  - CQ01:b1_gradient
objectives:
  - norm_emit: MINIMIZE
constraints:
"""

# examples/cnsga_tnk_cons.yaml in SLAC-ML/Badger, with one range given inline as in its
# examples/domain_scaling.yaml (`- q2: [-1, 0.5]`).
BADGER_TNK_CONS = """
variables:
  - x1
  - x2: [0, 3.14159]
objectives:
  - c1: MINIMIZE
  - y2: MINIMIZE
constraints:
  - y1:
      - GREATER_THAN
      - 0
  - c2:
      - LESS_THAN
      - 0.5
"""

# Badger's built-in template src/badger/built_in_templates/sphere_2d.yaml in xopt-org/Badger
# (generator.vocs, a string dump, left out: Badger reads the top-level vocs).
BADGER_SPHERE = """
additional_variables: []
badger_version: 1.5.4
constraint_formulas: {}
critical_constraint_names: []
description: sphere 2d test template
environment: {name: sphere_2d, params: {}}
formulas: {}
generator: {adaptive: true, name: neldermead}
initial_point_actions:
- type: add_curr
name: sphere_2d
observable_formulas: {}
relative_to_current: true
vocs:
  constants: {}
  constraints: {}
  objectives:
    f: {dtype: null, type: MinimizeObjective}
  observables: {}
  variables:
    x0: {default_value: null, domain: [0.475, 0.525], dtype: null, type: ContinuousVariable}
    x1: {default_value: null, domain: [0.475, 0.525], dtype: null, type: ContinuousVariable}
vrange_hard_limit: {}
vrange_limit_options:
  x0: {delta: 0.1, limit_option_idx: 0, ratio_curr: 0.1, ratio_full: 0.1}
  x1: {delta: 0.1, limit_option_idx: 0, ratio_curr: 0.1, ratio_full: 0.1}
xopt_version: 3.0.1
"""


def y(text: str) -> dict:
    return yaml.safe_load(text)


def without_constraints(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k != "constraints"}


# --- Xopt -------------------------------------------------------------------------------------


def test_tnk_vocs_with_a_map_gives_the_run_config():
    mapping = {
        "objective": {"name": "y1"},
        "outputs": {"y1": "TNK:Y1", "c1": "TNK:C1"},
        "variables": {"x1": {"setpoint": "TNK:X1:BCTRL", "unit": "rad", "max_travel": 0.5, "atol": 0.01}},
    }
    notes: list[str] = []
    cfg = vocs_to_config(y(TNK_VOCS), mapping, notes=notes)
    x1, x2 = cfg["variables"]
    assert (x1["setpoint"], x1["readback"], x1["unit"], x1["max_travel"], x1["atol"]) == (
        "TNK:X1:BCTRL",
        "TNK:X1:BACT",
        "rad",
        0.5,
        0.01,
    )
    assert (x2["setpoint"], x2["readback"], x2["unit"]) == ("x2", "x2_RBV", "")
    assert x2["max_travel"] == pytest.approx(0.1 * 3.14159)  # the stated default: 10 % of the range
    assert (x1["low"], x1["high"]) == (0.0, 3.14159)
    assert cfg["objective"] == {"name": "y1", "pvs": {"y1": "TNK:Y1"}, "expression": "y1", "direction": "minimize"}
    assert cfg["constraints"] == [
        {"name": "c1", "pv": "TNK:C1", "above": 0.0},
        {"name": "c2", "pv": "c2", "below": 0.5},
    ]
    assert "prior" not in cfg  # a constant prior: the constant has nowhere to go
    text = "\n".join(notes)
    for words in (
        "y2 dropped",
        "constants ['a']: dropped",
        "outputs.c2: the constraint is read from PV c2",
        "max_travel: 0.1 × each variable's range",
        "x2 → sp x2, rb x2_RBV",
        "steps: 20",
        "initial: one point, the machine's current setting",
    ):
        assert words in text, words
    assert validate(cfg).problem.constraints[1].below == 0.5  # RunConfig reads the constraints


def test_a_vocs_without_constraints_gives_a_config_that_runconfig_accepts():
    vocs = y(TNK_VOCS)
    del vocs["constraints"]
    cfg = vocs_to_config(vocs, {"objective": {"name": "y2"}})
    rc = RunConfig.model_validate(cfg)
    assert [v.name for v in rc.variables] == ["x1", "x2"] and rc.objective.direction == "minimize"
    assert rc.objective.name == "y2" and rc.objective.pvs == {"y2": "y2"}
    assert [v.readback_pv for v in rc.variables] == ["x1_RBV", "x2_RBV"]


def test_constants_become_prior_constants_with_a_prior_model():
    vocs = {
        "variables": {"QUAD:IN20:361:BCTRL": [-4.3, -2.1]},
        "objectives": {"total_size": "MINIMIZE"},
        "constants": {"SOLN:IN20:121:BCTRL": 0.48, "label": "run 7"},
    }
    notes: list[str] = []
    cfg = vocs_to_config(vocs, {"config": {"prior": {"model": "injector"}}}, notes=notes)
    assert cfg["prior"] == {"constants": {"SOLN:IN20:121:BCTRL": 0.48}, "model": "injector"}
    assert any("['label']: not numbers, dropped" in n for n in notes)
    assert any("prior.constants, the prior model's fixed inputs" in n for n in notes)
    RunConfig.model_validate(cfg)


def test_xopt3_config_carries_generator_and_stopping_condition():
    notes: list[str] = []
    cfg = vocs_to_config(y(XOPT3_CONFIG), {"travel_order": "as_written"}, notes=notes)
    assert cfg["acquisition"] == {"kind": "ucb", "beta": 0.5}
    assert cfg["steps"] == 11  # 12 evaluations, the first the current point
    assert [v["max_travel"] for v in cfg["variables"]] == [0.785397, 1.57079]  # 6 digits, rounded down
    assert cfg["constraints"] == [{"name": "c2", "pv": "c2", "below": 0.5}]
    assert any("evaluator: not used" in n for n in notes) and any("constants ['a']: dropped" in n for n in notes)
    assert detect_format(y(XOPT3_CONFIG)) == "vocs"


def test_a_travel_list_that_xopt_may_have_scrambled_is_refused_naming_the_pairs():
    # Xopt.yaml() writes the variables sorted and max_travel_distances as it was: x1, x2 may be a re-sort
    # of x2, x1, so the pairing is not known. By name in the map it is; or the user vouches for the file.
    with pytest.raises(InterchangeError, match=r"by position \(x1 0.25, x2 0.5\).*variables.NAME.max_travel"):
        vocs_to_config(y(XOPT3_CONFIG))
    by_name = {"variables": {"x1": {"max_travel": 0.5}, "x2": {"max_travel": 0.25}}}
    assert [v["max_travel"] for v in vocs_to_config(y(XOPT3_CONFIG), by_name)["variables"]] == [0.5, 0.25]
    unsorted = y(XOPT3_CONFIG)
    unsorted["generator"]["vocs"]["variables"] = {"x2": [0, 3.14159], "x1": [0, 3.14159]}  # not Xopt's writing
    assert [v["name"] for v in vocs_to_config(unsorted)["variables"]] == ["x2", "x1"]
    equal = y(XOPT3_CONFIG)
    equal["generator"]["max_travel_distances"] = [0.25, 0.25]  # any pairing gives the same travel
    assert [v["max_travel"] for v in vocs_to_config(equal)["variables"]] == [0.785397, 0.785397]


def test_longhand_vocs_reads_as_the_shorthand():
    m = {"objective": {"name": "y1"}}
    assert vocs_to_config(y(LONGHAND_VOCS), m) == vocs_to_config(y(TNK_VOCS), m)


def test_bounds_constraint_gives_one_constraint_per_side():
    vocs = {"variables": {"x": [0, 1]}, "objectives": {"f": "MAXIMIZE"}, "constraints": {"t": ["BOUNDS", 0.2, 0.9]}}
    notes: list[str] = []
    cfg = vocs_to_config(vocs, notes=notes)
    assert cfg["constraints"] == [
        {"name": "t_above", "pv": "t", "above": 0.2}, {"name": "t_below", "pv": "t", "below": 0.9}
    ]
    assert "constraints ['t']: BOUNDS, written as two constraints each" in "\n".join(notes)
    assert config_to_vocs(cfg)["constraints"] == {"t_above": ["GREATER_THAN", 0.2], "t_below": ["LESS_THAN", 0.9]}


# --- Badger -----------------------------------------------------------------------------------


def test_badger_fel_routine():
    notes: list[str] = []
    routine = y(BADGER_FEL)
    assert detect_format(routine) == "badger"
    cfg = badger_to_config(routine, notes=notes)
    rc = RunConfig.model_validate(cfg)
    assert rc.name == "FEL LI21 matching quads" and rc.description.startswith("Maximize FEL pulse energy")
    assert [v.setpoint_pv for v in rc.variables] == [f"QUAD:LI21:{n}:BCTRL" for n in (211, 221, 251, 271)]
    assert [v.readback_pv for v in rc.variables] == [f"QUAD:LI21:{n}:BACT" for n in (211, 221, 251, 271)]
    assert rc.variables[3].max_travel == pytest.approx(0.1 * (-4.287487983703613 + 7.801762104034424), rel=1e-5)
    assert rc.objective.direction == "maximize" and rc.objective.pvs == {"GDET_FEE1_241_ENRC": "GDET:FEE1:241:ENRC"}
    assert rc.acquisition.kind == "ei" and rc.initial.kind == "current"
    text = "\n".join(notes)
    assert "environment 'lcls_fel_surrogate': not used" in text and "add_rand" in text
    assert "numerical_optimizer not carried over" in text


def test_badger_routine_without_ranges_is_refused_then_taken_with_a_map():
    routine = y(BADGER_INJ_SURROGATE)
    with pytest.raises(InterchangeError, match=r"variables\.SOL1:solenoid_field_scale: the file gives no range"):
        badger_to_config(routine)
    ranges = {
        "SOL1:solenoid_field_scale": (0.2, 0.4),
        "SQ01:b1_gradient": (-0.02, 0.02),
        "CQ01:b1_gradient": (-0.02, 0.02),
    }
    mapping = {
        "variables": {n: {"low": lo, "high": hi} for n, (lo, hi) in ranges.items()},
        "outputs": {"norm_emit": "OTRS:IN20:571:EMITN_X"},
    }
    rc = RunConfig.model_validate(badger_to_config(routine, mapping))
    assert {v.name: (v.low, v.high) for v in rc.variables} == ranges
    assert rc.objective.pvs == {"norm_emit": "OTRS:IN20:571:EMITN_X"} and rc.objective.direction == "minimize"


def test_badger_tnk_cons_needs_one_objective_chosen():
    routine = y(BADGER_TNK_CONS)
    with pytest.raises(
        InterchangeError, match=r"objectives: Heron optimizes one objective and the file has 2 \(c1, y2\)"
    ):
        badger_to_config(routine, {"variables": {"x1": {"low": 0, "high": 3.14159}}})
    cfg = badger_to_config(routine, {"variables": {"x1": {"low": 0, "high": 3.14159}}, "objective": {"name": "y2"}})
    assert cfg["constraints"] == [{"name": "y1", "pv": "y1", "above": 0.0}, {"name": "c2", "pv": "c2", "below": 0.5}]
    assert [(v["name"], v["low"], v["high"]) for v in cfg["variables"]] == [("x1", 0.0, 3.14159), ("x2", 0.0, 3.14159)]


def test_badger_sphere_template_longhand_vocs_and_a_generator_heron_lacks():
    notes: list[str] = []
    rc = RunConfig.model_validate(badger_to_config(y(BADGER_SPHERE), notes=notes))
    assert [(v.name, v.low, v.high) for v in rc.variables] == [("x0", 0.475, 0.525), ("x1", 0.475, 0.525)]
    assert rc.acquisition.kind == "ei"
    text = "\n".join(notes)
    assert "generator 'neldermead': Heron runs Bayesian optimization with expected improvement" in text
    assert "relative_to_current: bounds are taken as saved" in text and "vrange_limit_options" in text


def test_badger_initial_points_and_critical_constraints():
    routine = y(BADGER_FEL)
    routine["initial_point_actions"] = []
    names = list(routine["vocs"]["variables"])
    routine["initial_points"] = {n: [lo, hi] for n, (lo, hi) in routine["vocs"]["variables"].items()}
    routine["vocs"]["constraints"] = {"BPMS:LI21:233:X": ["LESS_THAN", 1.5]}
    routine["critical_constraint_names"] = ["BPMS:LI21:233:X"]
    cfg = badger_to_config(routine)
    assert cfg["initial"]["kind"] == "fixed"
    assert cfg["initial"]["points"][1] == {n: routine["vocs"]["variables"][n][1] for n in names}
    assert cfg["constraints"] == [{"name": "BPMS:LI21:233:X", "pv": "BPMS:LI21:233:X", "below": 1.5, "critical": True}]
    assert "abort" not in cfg
    assert validate(cfg).constraints[0].critical


def test_interactive_answers_fill_what_the_file_lacks():
    asked: list[tuple[str, str | None]] = []
    answers = {
        "x1: low (the file gives no range)": "0",
        "x1: high": "3",
        "x1: setpoint PV": "TNK:X1",
        "x1: readback PV": "TNK:X1:RB",
        "x1: unit": "rad",
        "largest change per write, as a fraction of each range": "0.2",
        "which objective (c1, y2)": "y2",
        "objective y2: PV": "TNK:Y2",
    }

    def ask(question: str, default: str | None) -> str:
        asked.append((question, default))
        return answers.get(question, "")  # "" takes the default

    notes: list[str] = []
    cfg = badger_to_config(y(BADGER_TNK_CONS), ask=ask, notes=notes)
    x1, x2 = cfg["variables"]
    assert (x1["setpoint"], x1["readback"], x1["unit"], x1["low"], x1["high"]) == (
        "TNK:X1",
        "TNK:X1:RB",
        "rad",
        0.0,
        3.0,
    )
    assert x1["max_travel"] == pytest.approx(0.6) and x2["max_travel"] == pytest.approx(0.2 * 3.14159)
    assert (x2["setpoint"], x2["readback"]) == ("x2", "x2_RBV")  # Enter took the defaults shown
    assert ("x2: readback PV", "x2_RBV") in asked and ("constraint y1: PV", "y1") in asked
    assert cfg["objective"]["pvs"] == {"y2": "TNK:Y2"}
    assert not any("PVs not in the map" in n for n in notes)  # answered, not assumed


# --- refusals name the field ------------------------------------------------------------------


@pytest.mark.parametrize(
    "change, words",
    [
        ({"objectives": {"y1": "EXPLORE"}}, "objectives.y1: EXPLORE has no Heron equivalent"),
        (
            {"variables": {"x1": {"type": "DiscreteVariable", "values": [1, 2]}}},
            "variables.x1: DiscreteVariable is not supported",
        ),
        ({"variables": {"x1": [2, 1]}}, "variables.x1: low 2.0 > high 1.0"),
        ({"variables": {"x1": [0, "pi"]}}, "variables.x1: expected a finite number, got 'pi'"),
        ({"constraints": {"c1": ["EQUAL_TO", 0]}}, "constraints.c1: expected [LESS_THAN, x]"),
        ({"objectives": {}}, "objectives: none given"),
        ({"variables": {}}, "variables: give at least one"),
        ({"domain": 1}, "unknown fields ['domain']"),
    ],
)
def test_bad_vocs_refused_naming_the_field(change, words):
    vocs = {**y(TNK_VOCS), "objectives": {"y1": "MINIMIZE"}, **change}
    with pytest.raises(InterchangeError) as err:
        vocs_to_config(vocs)
    assert words in str(err.value)


@pytest.mark.parametrize(
    "mapping, words",
    [
        ({"variables": {"x9": {"setpoint": "X9"}}}, "map: variables.x9: not in the file"),
        ({"outputs": {"y9": "Y9"}}, "map: outputs.y9: not in the file"),
        ({"variables": {"x1": {"tolerance": 1}}}, "map: variables.x1.tolerance: Extra inputs are not permitted"),
        ({"max_travel": 2}, "map: max_travel: Input should be less than or equal to 1"),
        ({"objective": {"name": "y3"}}, "objective.name: 'y3' is not one of the file's objectives"),
        ({"objective": {"pvs": {"a": "A", "b": "B"}}}, "objective.expression: give it, to combine the pvs a, b"),
        (
            {"objective": {"pvs": {"a": "A"}, "expression": "a + q"}},
            "objective: expression 'a + q' uses unknown name 'q'",
        ),
        ({"config": {"steps": -1}}, "the run config is refused: steps: Input should be greater than or equal to 0"),
        ({"config": {"variables": []}}, "map: config.variables: set these through the map's variables"),
    ],
)
def test_bad_maps_refused_naming_the_field(mapping, words):
    with pytest.raises(InterchangeError) as err:
        vocs_to_config({**y(TNK_VOCS), "objectives": {"y1": "MINIMIZE"}}, mapping)
    assert words in str(err.value)


def test_other_refusals():
    with pytest.raises(InterchangeError, match="cannot tell the format"):
        detect_format({"parameters": {"x": [0, 1]}})
    routine = y(BADGER_FEL)
    routine["critical_constraint_names"] = ["nope"]
    with pytest.raises(InterchangeError, match=r"critical_constraint_names: \['nope'\] are not constraints"):
        badger_to_config(routine)
    routine = y(BADGER_FEL)
    routine["formulas"] = {"GDET:FEE1:241:ENRC": "`GDET:FEE1:241:ENRC` * 2"}
    with pytest.raises(InterchangeError, match=r"outputs\.GDET:FEE1:241:ENRC: the objective .* is a Badger formula"):
        badger_to_config(routine)
    cfg = y((CONFIGS / "amis.yaml").read_text())
    cfg["variables"][0]["low"] = cfg["variables"][0]["high"] = 0
    with pytest.raises(
        InterchangeError, match="variables.AMIS:Q1:CURRENT: low = high = 0; an Xopt variable needs low < high"
    ):
        config_to_vocs(cfg)
    with pytest.raises(InterchangeError, match=r"constraints\.0: give exactly one of below and above"):
        config_to_vocs({**cfg, "constraints": [{"name": "c", "pv": "C"}]})


# --- round trips ------------------------------------------------------------------------------


def same_run(a: RunConfig, b: RunConfig) -> None:
    assert [(v.setpoint_pv, v.readback_pv) for v in a.variables] == [
        (v.setpoint_pv, v.readback_pv) for v in b.variables
    ]
    strip = {"variables": {"__all__": {"setpoint", "readback"}}}
    assert a.model_dump(exclude=strip) == b.model_dump(exclude=strip)


@pytest.mark.parametrize("name", ["injector_9d", "injector_13d", "amis"])
def test_run_config_to_vocs_and_map_and_back(name):
    original = y((CONFIGS / f"{name}.yaml").read_text())
    original["constraints"] = [{"name": "charge", "pv": "BPMS:IN20:221:TMIT", "above": 1e8}]
    vocs = config_to_vocs(original)
    assert vocs["objectives"] == {original["objective"]["name"]: original["objective"]["direction"].upper()}
    assert vocs["constraints"] == {"charge": ["GREATER_THAN", 1e8]}
    as_files = [yaml.safe_load(yaml.safe_dump(d, sort_keys=False)) for d in (vocs, config_to_mapping(original))]
    back = vocs_to_config(*as_files)
    assert back["constraints"] == original["constraints"]
    same_run(validate(back), validate(original))


def test_an_export_names_no_write_the_run_does_not_make():
    # Badger passes VOCS constants to the environment's set_variables: a prior's fixed input exported as
    # one was written on every evaluation. They travel in the map, and come back from it.
    original = y((CONFIGS / "injector_9d.yaml").read_text())
    original["prior"] = {**original["prior"], "constants": {"ACCL:IN20:300:L0A_PDES": -9.53}}
    notes: list[str] = []
    vocs, mapping = config_to_vocs(original, notes), config_to_mapping(original)
    written = {v.name for v in validate(original).variables}
    assert vocs["constants"] == {} and set(vocs["variables"]) == written
    assert any("kept in the map, not as VOCS constants" in n for n in notes)
    assert mapping["config"]["prior"]["constants"] == {"ACCL:IN20:300:L0A_PDES": -9.53}
    same_run(validate(vocs_to_config(vocs, mapping)), validate(original))
    xopt = pytest.importorskip("xopt")  # in Xopt's own schema too, where it is installed (`.[bench-xopt]`)
    parsed = xopt.VOCS(**vocs)
    assert not parsed.constant_names and set(parsed.variable_names) == written


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (yaml.safe_dump({"variables": {"Q1\nend_action: set_best\n# ": [0, 1]}, "objectives": {"f": "MINIMIZE"}}),
         "is not a name (empty, or holding control characters)"),
        ("variables: {Q1: [0, .inf]}\nobjectives: {f: MINIMIZE}\n", "variables.Q1: expected a finite number, got inf"),
        (bytes(range(256)), "not a UTF-8 text file"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        (yaml.safe_dump({"variables": {f"Q{i}": [0, 1] for i in range(10_001)}}), "10001 given, at most 10000"),
        ("x" * (4 * 2**20 + 1), "a config file is at most 4194304 bytes"),
    ],
    ids=["injected-key", "inf-bound", "binary", "deep", "too-many", "too-large"],
)
def test_import_refuses_a_bad_file_in_one_line(tmp_path, text, says):
    src = tmp_path / "routine.yaml"
    src.write_bytes(text if isinstance(text, bytes) else text.encode())
    r = heron("config", "import", str(src), "--no-input")
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert r.stdout == ""  # nothing written, so nothing half-written


def test_vocs_to_config_and_back():
    vocs = {**y(TNK_VOCS), "objectives": {"y1": "MINIMIZE"}, "constants": {}, "observables": []}
    again = config_to_vocs(vocs_to_config(vocs))
    assert again == {
        "variables": {"x1": [0.0, 3.14159], "x2": [0.0, 3.14159]},
        "objectives": {"y1": "MINIMIZE"},
        "constraints": {"c1": ["GREATER_THAN", 0.0], "c2": ["LESS_THAN", 0.5]},
        "constants": {},
        "observables": [],
    }
    assert (
        config_to_vocs(vocs_to_config(y(LONGHAND_VOCS), {"objective": {"name": "y1"}}))["constraints"]
        == again["constraints"]
    )


# --- the CLI, end to end ----------------------------------------------------------------------


def heron(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=120,
    )


def test_cli_import_and_export(tmp_path):
    src = tmp_path / "fel_quads.yaml"
    src.write_text(BADGER_FEL)
    out = tmp_path / "fel_heron.yaml"
    r = heron("config", "import", str(src), "--out", str(out), "--max-travel", "0.05")
    assert r.returncode == 0, r.stderr
    assert "note: environment 'lcls_fel_surrogate': not used" in r.stderr
    assert "0.05 × each variable's range" in r.stderr
    assert "# note: max_travel: 0.05" in out.read_text()  # the assumptions travel with the file
    rc = RunConfig.from_yaml(out)
    assert rc.variables[0].max_travel == pytest.approx(0.05 * (7.083395004272461 - 3.2707419395446777), rel=1e-5)
    r = heron(
        "config", "export", str(out), "--out", str(tmp_path / "vocs.yaml"), "--map-out", str(tmp_path / "map.yaml")
    )
    assert r.returncode == 0, r.stderr
    assert y((tmp_path / "vocs.yaml").read_text())["variables"] == y(BADGER_FEL)["vocs"]["variables"]
    back = tmp_path / "back.yaml"
    r = heron("config", "import", str(tmp_path / "vocs.yaml"), "--map", str(tmp_path / "map.yaml"), "--out", str(back))
    assert r.returncode == 0, r.stderr
    same_run(RunConfig.from_yaml(back), rc)


def test_cli_import_to_stdout_with_a_map_and_refusals(tmp_path):
    src = tmp_path / "tnk.yaml"
    src.write_text(TNK_VOCS)
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({"outputs": {"y1": "TNK:Y1"}}))
    r = heron(
        "config", "import", str(src), "--format", "vocs", "--map", str(tmp_path / "map.yaml"), "--objective", "y1"
    )
    assert r.returncode == 0, r.stderr
    cfg = y(r.stdout)
    assert cfg["name"] == "tnk" and cfg["objective"]["pvs"] == {"y1": "TNK:Y1"} and len(cfg["constraints"]) == 2
    r = heron("config", "import", str(src))
    assert r.returncode == 2 and "heron config import: " + str(src) + ": objectives: Heron optimizes one" in r.stderr
    r = heron("config", "import", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "cannot read" in r.stderr
    (tmp_path / "bad_map.yaml").write_text("variables: {x1: {setpont: X}}\n")
    r = heron("config", "import", str(src), "--map", str(tmp_path / "bad_map.yaml"))
    assert r.returncode == 2 and "map: variables.x1.setpont: Extra inputs are not permitted" in r.stderr


def test_cli_import_asks_on_a_terminal(tmp_path):
    src = tmp_path / "inj.yaml"
    src.write_text(BADGER_INJ_SURROGATE)
    out = tmp_path / "inj_heron.yaml"
    # max travel; per variable: low, high, setpoint, readback, unit; then the objective's PV (Enter: the default)
    answers = ["0.25"]
    for low, high, sp in (
        ("0.2", "0.4", "SOLN:IN20:121:BCTRL"),
        ("-0.02", "0.02", "QUAD:IN20:122:BCTRL"),
        ("-0.02", "0.02", "QUAD:IN20:121:BCTRL"),
    ):
        answers += [low, high, sp, "", "kG"]
    answers += ["OTRS:IN20:571:EMITN_X"]
    primary, secondary = pty.openpty()
    os.write(primary, ("\n".join(answers) + "\n").encode())
    p = subprocess.run(
        [sys.executable, "-m", "service.cli", "config", "import", str(src), "--out", str(out)],
        cwd=REPO,
        stdin=secondary,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    os.close(secondary)
    os.close(primary)
    assert p.returncode == 0, p.stderr
    assert "SOL1:solenoid_field_scale: readback PV [SOLN:IN20:121:BACT]" in p.stdout  # the prompt, with its default
    rc = RunConfig.from_yaml(out)
    assert [v.setpoint_pv for v in rc.variables] == [
        "SOLN:IN20:121:BCTRL",
        "QUAD:IN20:122:BCTRL",
        "QUAD:IN20:121:BCTRL",
    ]
    assert [v.readback_pv for v in rc.variables] == ["SOLN:IN20:121:BACT", "QUAD:IN20:122:BACT", "QUAD:IN20:121:BACT"]
    assert [v.unit for v in rc.variables] == ["kG"] * 3 and rc.variables[0].max_travel == pytest.approx(0.05)
    assert rc.objective.pvs == {"norm_emit": "OTRS:IN20:571:EMITN_X"}


# --- heron runs export --format xopt ----------------------------------------------------------


def test_runs_export_xopt(tmp_path):
    from service.store import Evaluation, RunStore

    config = {
        "variables": [{"name": "Q1:BCTRL", "low": -1, "high": 1}, {"name": "Q2:BCTRL", "low": -1, "high": 1}],
        "objective": {"name": "size", "pvs": {"s": "SIZE"}, "expression": "s"},
        "constraints": [{"name": "loss", "pv": "BLM:1", "below": 3.0}],
    }
    store = RunStore(tmp_path / "runs.sqlite")
    run = store.create_run("toy", yaml.safe_dump(config))
    for i, (obj, observed) in enumerate([(2.0, True), (1.5, True), (math.nan, False), (1.2, False), (1.0, True)]):
        store.add_evaluation(
            run,
            Evaluation(
                idx=i,
                step=i,
                kind="step",
                x={"Q1:BCTRL": 0.1 * i, "Q2:BCTRL": -0.1 * i},
                objective=obj,
                observed=observed,
                channel_values={"SIZE": obj, "BLM:1": 0.5 * i},
            ),
        )
    store.close()
    out = tmp_path / "xopt.csv"
    r = heron("runs", "--store", str(tmp_path / "runs.sqlite"), "export", "--format", "xopt", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "3 evaluations" in r.stdout and "2 left out" in r.stdout
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["Q1:BCTRL", "Q2:BCTRL", "size", "loss", "SIZE"]  # SIZE: the objective's PV, an observable
    assert [float(r["size"]) for r in rows] == [2.0, 1.5, 1.0]
    assert [float(r["Q1:BCTRL"]) for r in rows] == pytest.approx([0.0, 0.1, 0.4])
    assert [float(r["loss"]) for r in rows] == [0.0, 0.5, 2.0]
