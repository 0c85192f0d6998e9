"""Badger 1.x on Heron's files, in a process of its own: Badger reads its settings from $HOME/.config and
imports its plugins when it is imported, so the tests run it here, with a home and a plugin folder of
their own (`$HERON_BADGER_ROOT`), never the user's.

    python badger_driver.py run ROUTINE.yaml SPEC.json   # load a routine as Badger does, run its initial
                                                          # points and one generated step on a toy environment
    python badger_driver.py save SPEC.json OUT.yaml      # save a routine with Badger's own API

SPEC.json: {"variables": {name: [low, high]}, "observables": [names], "values": {name: a constant
observable; the others are one bowl}, "writes": path, and for `save` a "routine" dict of Routine's
keyword arguments}. Prints one JSON line of what Badger made of the file.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

# The toy environment: every write is appended to spec["writes"]; an observable is a bowl or a constant.
TOY_ENV = '''
import json, os
from badger import environment

SPEC = json.loads(open(os.environ["HERON_TOY_SPEC"]).read())


class Environment(environment.Environment):
    name = "heron_toy"
    variables = {k: list(v) for k, v in SPEC["variables"].items()}
    observables = list(SPEC["observables"])
    _x = {k: (lo + hi) / 2 for k, (lo, hi) in SPEC["variables"].items()}

    def get_variables(self, variable_names):
        return {n: self._x[n] for n in variable_names}

    def set_variables(self, variable_inputs):
        with open(SPEC["writes"], "a") as f:
            f.write(json.dumps({k: float(v) for k, v in variable_inputs.items()}) + "\\n")
        self._x.update(variable_inputs)

    def get_observables(self, observable_names):
        bowl = sum(((self._x[k] - lo) / (hi - lo) - 0.3) ** 2 for k, (lo, hi) in SPEC["variables"].items())
        return {n: SPEC.get("values", {}).get(n, bowl) for n in observable_names}
'''


def _install(root: Path, spec_path: Path) -> None:
    """Badger's settings and the toy plugin under `root`, before Badger is imported."""
    plugin = root / "plugins" / "environments" / "heron_toy"
    plugin.mkdir(parents=True, exist_ok=True)
    (plugin / "__init__.py").write_text(TOY_ENV)
    (plugin / "configs.yaml").write_text("name: heron_toy\ndescription: toy bowl\nversion: '0.1'\ndependencies: []\n")
    settings = root / "home" / ".config"
    settings.mkdir(parents=True, exist_ok=True)
    (settings / "config.yaml").write_text(f"BADGER_PLUGIN_ROOT:\n  value: {root / 'plugins'}\n  is_path: true\n")
    os.environ["HOME"] = str(root / "home")
    os.environ["HERON_TOY_SPEC"] = str(spec_path)


def run(routine_file: Path) -> dict:
    import pandas as pd
    import yaml
    from badger.core import run_routine
    from badger.routine import Routine, calculate_initial_points

    routine = Routine(**yaml.safe_load(routine_file.read_text()))
    if routine.initial_points is None:  # what Badger's GUI does before a run
        points = calculate_initial_points(routine.initial_point_actions, routine.vocs, routine.environment)
        routine.initial_points = pd.DataFrame(points)
    evaluations: list[dict] = []
    first = len(routine.initial_points)

    def evaluated(data: pd.DataFrame) -> None:
        evaluations.extend(data.to_dict("records"))

    try:
        run_routine(routine, lambda: 2 if len(evaluations) > first else 0, lambda c: None, evaluated, None)
    except Exception as err:  # BadgerRunTerminated: the stop after one generated step
        if type(err).__name__ != "BadgerRunTerminated":
            raise
    travel = routine.generator.max_travel_distances
    return {
        "variables": routine.vocs.variable_names,
        "bounds": {n: list(v.domain) for n, v in routine.vocs.variables.items()},
        "objectives": {n: type(o).__name__ for n, o in routine.vocs.objectives.items()},
        "constraints": routine.vocs.constraint_names,
        "constants": routine.vocs.constant_names,
        "critical": list(routine.critical_constraint_names or []),
        "travel": None if travel is None else dict(zip(routine.vocs.variable_names, travel, strict=True)),
        "generator": routine.generator.name,
        "evaluations": len(evaluations),
        "initial": first,
    }


def save(spec: dict, out: Path) -> dict:
    from badger.routine import Routine
    from xopt import VOCS

    kwargs = dict(spec["routine"])
    kwargs["vocs"] = VOCS(**kwargs["vocs"])
    out.write_text(Routine(**kwargs).yaml())
    return {"saved": str(out)}


def main() -> None:
    command, *args = sys.argv[1:]
    spec_path = Path(args[1] if command == "run" else args[0])
    _install(Path(os.environ["HERON_BADGER_ROOT"]), spec_path)
    result = run(Path(args[0])) if command == "run" else save(json.loads(spec_path.read_text()), Path(args[1]))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
