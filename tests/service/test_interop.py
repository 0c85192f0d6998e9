"""Heron's exports read by Xopt's and Badger's own classes, and files those save read by Heron.

Xopt 3.2.2 and Badger 1.6.0 are the `test-interop` extra (`make test` installs it); without them these
tests skip. Badger runs in a process of its own with a home and plugin folder of the test's
(tests/badger_driver.py). The round trip Heron → file + map → Heron is checked without them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.interchange import (
    config_to_badger,
    config_to_mapping,
    config_to_vocs,
    config_to_xopt,
    round_trip,
)

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "service" / "share" / "configs"
DRIVER = REPO / "tests" / "badger_driver.py"
EXPORTS = {
    "vocs": lambda c: config_to_vocs(c),
    "xopt": lambda c: config_to_xopt(c, "heron_toy_eval.evaluate"),
    "badger": lambda c: config_to_badger(c, "heron_toy"),
}


def shipped(name: str) -> dict:
    return {"name": name, **yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())}


def constrained() -> dict:
    """The shipped constrained config with a critical constraint beside its expression constraint, both
    with constraint priors."""
    cfg = shipped("injector_9d_constrained")
    (emit,) = cfg["constraints"]
    cfg["constraints"] = [emit, {"name": "charge", "pv": "BPMS:IN20:221:TMIT", "above": 1e8, "critical": True,
                                 "prior": {"output": "norm_emit_y", "weight": {"kind": "fixed", "w": 0.5}}}]
    return cfg


CASES = {name: (lambda n=name: shipped(n)) for name in sorted(p.stem for p in CONFIGS.glob("*.yaml"))}
CASES["constrained+critical"] = constrained


def as_written(data: dict) -> dict:
    """What the CLI writes and reads back (YAML, keys in order)."""
    return yaml.safe_load(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))


@pytest.mark.parametrize("fmt", list(EXPORTS))
@pytest.mark.parametrize("case", list(CASES))
def test_export_then_import_with_the_map_is_the_identity(case, fmt):
    config = CASES[case]()
    exported, mapping = as_written(EXPORTS[fmt](config)), as_written(config_to_mapping(config))
    assert round_trip(config, exported, fmt, mapping) == []
    lost = {".".join(d.path) for d in round_trip(config, exported, fmt)}
    assert "prior.model" in lost  # no VOCS, Xopt config or routine holds the prior: the map is needed
    if case == "constrained+critical":
        assert {"constraints.0.expression", "constraints.1.prior"} <= lost
        assert ("constraints.1.critical" in lost) == (fmt != "badger")  # a routine holds critical constraints


def heron(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=cwd, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_export_without_the_map_is_refused_unless_lossy(tmp_path):
    src = tmp_path / "cfg.yaml"
    src.write_text(yaml.safe_dump(constrained(), sort_keys=False))
    r = heron("config", "export", str(src), "--format", "badger", "--environment", "heron_toy")
    assert r.returncode == 1 and r.stdout == ""
    assert "a badger file alone cannot hold" in r.stderr and "constraints.1.prior" in r.stderr, r.stderr
    r = heron("config", "export", str(src), "--format", "xopt")
    assert r.returncode == 2 and "--format xopt needs --evaluator MODULE.FUNCTION" in r.stderr
    r = heron("config", "export", str(src), "--format", "badger", "--environment", "heron_toy", "--lossy")
    assert r.returncode == 0 and "lost (--lossy): " in r.stderr
    assert yaml.safe_load(r.stdout)["critical_constraint_names"] == ["charge"]


def test_relative_model_paths_follow_the_files_that_hold_them(tmp_path):
    (tmp_path / "site" / "models").mkdir(parents=True)
    cfg = {**shipped("injector_9d"), "prior": {"model": "models/injector.yaml", "calibration": "cal.json"}}
    (tmp_path / "site" / "run.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    r = heron("config", "export", "site/run.yaml", "--format", "vocs", "--out", "out/vocs.yaml", "--map-out",
              "out/maps/map.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    prior = yaml.safe_load((tmp_path / "out" / "maps" / "map.yaml").read_text())["config"]["prior"]
    assert prior["model"] == "../../site/models/injector.yaml" and prior["calibration"] == "../../site/cal.json"
    r = heron("config", "import", "out/vocs.yaml", "--map", "out/maps/map.yaml", "--out", "elsewhere/run.yaml",
              cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    back = yaml.safe_load((tmp_path / "elsewhere" / "run.yaml").read_text())
    assert back["prior"]["model"] == "../site/models/injector.yaml"  # the same file, seen from elsewhere/
    assert {k: v for k, v in back.items() if k != "prior"} == {k: v for k, v in cfg.items() if k != "prior"}


# --- Xopt's own classes ---------------------------------------------------------------------------------

TOY_EVAL = """
def evaluate(inputs):
    bowl = sum((float(v) - 0.5) ** 2 for k, v in inputs.items() if not k.startswith("_"))
    return {name: bowl if value is None else value for name, value in OUTPUTS.items()}
"""


@pytest.fixture
def xopt(tmp_path, monkeypatch):
    xopt = pytest.importorskip("xopt")
    monkeypatch.syspath_prepend(str(tmp_path))
    return xopt


def evaluator_module(tmp_path: Path, outputs: dict[str, float | None]) -> str:
    """An Xopt evaluator, each output a bowl in the variables (None) or the constant given: its function's
    import path, a module of the test's own (Python keeps the modules it has imported)."""
    module = f"heron_toy_eval_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{module}.py").write_text(f"OUTPUTS = {outputs!r}\n" + TOY_EVAL)
    return f"{module}.evaluate"


def test_xopt_loads_the_export_runs_a_step_and_keeps_each_travel_with_its_variable(tmp_path, xopt):
    config = constrained()
    vocs = config_to_vocs(config)
    evaluate = evaluator_module(tmp_path, {**dict.fromkeys([*vocs["objectives"], *vocs["observables"]]),
                                           "emit_x": 0.5, "charge": 2e8})  # both constraints hold
    exported = as_written(config_to_xopt(config, evaluate))
    X = xopt.Xopt.from_yaml(yaml.safe_dump(exported, sort_keys=False))
    assert X.vocs.constant_names == [] and set(X.vocs.variable_names) == {v["name"] for v in config["variables"]}
    X.random_evaluate(2)
    X.step()
    assert len(X.data) == 3
    expected = {v["name"]: v["max_travel"] / (v["high"] - v["low"]) for v in config["variables"]}
    for saved in (X, xopt.Xopt.from_yaml(X.yaml())):  # and after Xopt saved and reloaded it
        travel = dict(zip(saved.vocs.variable_names, saved.generator.max_travel_distances, strict=True))
        assert travel == pytest.approx(expected)


def test_a_file_saved_by_xopt_imports_and_its_scrambled_travel_is_refused(tmp_path, xopt):
    from xopt.generators.bayesian import ExpectedImprovementGenerator

    vocs = xopt.VOCS(variables={"SOLN": [0.0, 1.0], "QUAD": [0.0, 4.0]}, objectives={"size": "MINIMIZE"},
                     constraints={"emit": ["LESS_THAN", 1.0]})
    evaluate = evaluator_module(tmp_path, {"size": None, "emit": 0.5})
    for travel, name in (([0.25, 0.25], "equal"), ([0.00625, 0.0025], "distinct")):
        X = xopt.Xopt(generator=ExpectedImprovementGenerator(vocs=vocs, max_travel_distances=travel),
                      evaluator=xopt.Evaluator(function=evaluate))
        (tmp_path / f"{name}.yaml").write_text(X.yaml())
    # Xopt itself pairs the reloaded list with the sorted variables: SOLN's travel went to QUAD
    reloaded = xopt.Xopt.from_yaml((tmp_path / "distinct.yaml").read_text())
    assert dict(zip(reloaded.vocs.variable_names, reloaded.generator.max_travel_distances, strict=True)) == {
        "QUAD": 0.00625, "SOLN": 0.0025}
    r = heron("config", "import", str(tmp_path / "equal.yaml"), "--no-input")
    assert r.returncode == 0, r.stderr
    cfg = yaml.safe_load(r.stdout)
    assert {v["name"]: (v["low"], v["high"], v["max_travel"]) for v in cfg["variables"]} == {
        "QUAD": (0.0, 4.0, 1.0), "SOLN": (0.0, 1.0, 0.25)}
    assert cfg["constraints"] == [{"name": "emit", "pv": "emit", "below": 1.0}]
    r = heron("config", "import", str(tmp_path / "distinct.yaml"), "--no-input")
    assert r.returncode == 2 and "by position (QUAD 0.00625, SOLN 0.0025)" in r.stderr, r.stderr
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(
        {"variables": {"SOLN": {"max_travel": 0.00625}, "QUAD": {"max_travel": 0.01}}}))
    r = heron("config", "import", str(tmp_path / "distinct.yaml"), "--map", str(tmp_path / "map.yaml"))
    assert r.returncode == 0, r.stderr
    assert {v["name"]: v["max_travel"] for v in yaml.safe_load(r.stdout)["variables"]} == {
        "QUAD": 0.01, "SOLN": 0.00625}


# --- Badger's own classes -------------------------------------------------------------------------------


def badger(tmp_path: Path, *args: str) -> dict:
    pytest.importorskip("badger")
    r = subprocess.run([sys.executable, str(DRIVER), *args], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "HERON_BADGER_ROOT": str(tmp_path / "badger"), "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def toy_spec(tmp_path: Path, vocs: dict, **extra) -> Path:
    spec = {"variables": vocs["variables"], "writes": str(tmp_path / "writes.jsonl"),
            "observables": [*vocs["objectives"], *vocs["constraints"], *vocs.get("observables", [])], **extra}
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    return path


def test_badger_runs_the_exported_routine_and_writes_only_the_variables(tmp_path):
    config = constrained()
    config["prior"] = {**config["prior"], "constants": {"ACCL:IN20:300:L0A_PDES": -9.53}}  # model context only
    routine = tmp_path / "routine.yaml"
    src = tmp_path / "cfg.yaml"
    src.write_text(yaml.safe_dump(config, sort_keys=False))
    r = heron("config", "export", str(src), "--format", "badger", "--environment", "heron_toy", "--out",
              str(routine), "--map-out", str(tmp_path / "map.yaml"))
    assert r.returncode == 0, r.stderr
    saved = yaml.safe_load(routine.read_text())
    spec = toy_spec(tmp_path, saved["vocs"], values={"emit_x": 0.5, "charge": 2e8})  # both constraints hold
    seen = badger(tmp_path, "run", str(routine), str(spec))
    names = {v["name"] for v in config["variables"]}
    assert set(seen["variables"]) == names and seen["constants"] == []
    assert seen["constraints"] == ["emit_x", "charge"] and seen["critical"] == ["charge"]
    assert seen["generator"] == "expected_improvement" and seen["evaluations"] == seen["initial"] + 1 == 2
    assert seen["travel"] == pytest.approx({v["name"]: v["max_travel"] / (v["high"] - v["low"])
                                            for v in config["variables"]})
    writes = [json.loads(line) for line in (tmp_path / "writes.jsonl").read_text().splitlines()]
    assert len(writes) == 2 and all(set(w) == names for w in writes)  # never the prior's fixed input


def test_a_routine_saved_by_badger_imports_with_its_critical_constraint_and_initial_points(tmp_path):
    vocs = {"variables": {"x1": [-1.0, 1.0], "x0": [-1.0, 0.5]}, "objectives": {"f": "MINIMIZE"},
            "constraints": {"g": ["LESS_THAN", 0.5]}}
    routine = {"name": "my-routine", "environment": {"name": "heron_toy"}, "vocs": vocs,
               "generator": {"name": "upper_confidence_bound", "beta": 2.0, "max_travel_distances": [0.1, 0.1]},
               "initial_points": {"x0": [0.1, 0.2], "x1": [0.3, 0.4]}, "critical_constraint_names": ["g"]}
    spec = toy_spec(tmp_path, vocs, routine=routine)
    badger(tmp_path, "save", str(spec), str(tmp_path / "saved.yaml"))
    saved = yaml.safe_load((tmp_path / "saved.yaml").read_text())
    assert "vocs" in saved["generator"] and "vocs" not in saved  # Badger 1.6 keeps Xopt 3's layout
    r = heron("config", "import", str(tmp_path / "saved.yaml"), "--no-input")
    assert r.returncode == 0, r.stderr
    cfg = yaml.safe_load(r.stdout)
    assert cfg["name"] == "my-routine" and cfg["acquisition"] == {"kind": "ucb", "beta": 2.0}
    assert cfg["constraints"] == [{"name": "g", "pv": "g", "critical": True, "below": 0.5}]
    assert cfg["initial"] == {"kind": "fixed", "points": [{"x0": 0.1, "x1": 0.3}, {"x0": 0.2, "x1": 0.4}]}
    assert [(v["name"], v["max_travel"]) for v in cfg["variables"]] == [("x0", 0.15), ("x1", 0.2)]
    r = heron("config", "import", str(tmp_path / "saved.yaml"), "--format", "vocs")
    assert r.returncode == 2 and "this is a Badger routine" in r.stderr  # as a VOCS it would lose both


def test_a_run_seeds_from_an_xopt_dump_with_the_same_variables_only(tmp_path, xopt):
    from xopt.generators.bayesian import ExpectedImprovementGenerator

    from service.config import RunConfig
    from service.daemon.seeding import find_seed
    from service.errors import ConfigError

    evaluate = evaluator_module(tmp_path, {"objective": None})
    vocs = xopt.VOCS(variables={"A:BCTRL": [-2.0, 2.0], "B:BCTRL": [-2.0, 2.0]}, objectives={"objective": "MINIMIZE"})
    X = xopt.Xopt(generator=ExpectedImprovementGenerator(vocs=vocs), evaluator=xopt.Evaluator(function=evaluate))
    X.random_evaluate(6)
    X.dump(str(tmp_path / "dump.yaml"))  # also the shape of a Badger run archive: a routine with its data
    variables = [{"name": n, "low": -2.0, "high": 2.0, "max_travel": 1.0} for n in ("A:BCTRL", "B:BCTRL")]
    cfg = RunConfig.model_validate({"variables": [{**variables[0], "low": 0.0}, variables[1]],
                                    "objective": {"pvs": {"y": "Y"}, "expression": "y"},
                                    "initial": {"kind": "from_file", "file": "dump.yaml"}})
    cfg._source = tmp_path / "run.yaml"
    _, source = find_seed(cfg, store=None)
    assert source is not None
    seed = source.inside(cfg)
    inside = [(dict(zip(("A:BCTRL", "B:BCTRL"), row[:2], strict=True)), row[2])
              for row in X.data[["A:BCTRL", "B:BCTRL", "objective"]].itertuples(index=False) if row[0] >= 0.0]
    assert seed.dropped == 6 - len(inside)
    assert seed.pairs == [(pytest.approx(x), pytest.approx(y)) for x, y in inside]
    one = RunConfig.model_validate({**cfg.model_dump(), "variables": variables[:1]})
    one._source = cfg.source
    with pytest.raises(ConfigError, match=r"dump.yaml tuned other variables \(A:BCTRL, B:BCTRL\)"):
        find_seed(one, store=None)
