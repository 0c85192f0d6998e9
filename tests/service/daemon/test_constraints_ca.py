"""Constraints end to end: the daemon measures them on the simulated injector IOC over Channel Access,
stores them per evaluation and serves their values, limits and violation counts as PVs."""

import time
import xml.etree.ElementTree as ET

import pytest
import yaml

from service.store import RunStore
from tests.service.daemon.conftest import OPERATOR, SMALL, get, msg, setpoints, wait_state
from tests.service.daemon.test_ca import start
from tests.service.daemon.test_operator_pvs import Monitor, _at
from tests.service.daemon.test_screen import SCREEN, by_name, run_script

pytestmark = pytest.mark.timeout(180)

CONSTRAINTS = [
    {"name": "emit_x", "pvs": {"ex": "norm_emit_x"}, "expression": "ex * 1e6", "below": 1.05},  # µm
    {"name": "size_x", "pv": "OTRS:IN20:571:XRMS", "above": 1.0},  # µm: always holds on this machine
]


def test_constraint_values_limits_and_violations_are_served_and_stored(machine, configs, store_path):
    (configs / "constrained.yaml").write_text(yaml.safe_dump({**SMALL, "constraints": CONSTRAINTS}))
    monitors = {name: Monitor(name) for name in ("CON_VALUES", "VIOLATIONS")}
    try:
        run_id = start("constrained", store_path)
        assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
        time.sleep(0.3)  # the last updates' monitors
    finally:
        for m in monitors.values():
            m.close()
    store = RunStore(store_path)
    evals = store.evaluations(run_id)
    assert len(evals) == 2 + 5
    for e in evals:
        assert e.constraints["emit_x"] == pytest.approx(e.channel_values["norm_emit_x"] * 1e6)
        assert e.constraints["size_x"] == e.channel_values["OTRS:IN20:571:XRMS"]
        assert e.held == {"emit_x": e.constraints["emit_x"] < 1.05, "size_x": True}
    violated = sum(not e.held["emit_x"] for e in evals)
    # both sides of the limit; measured in two runs: 0.972 and 1.085–1.088 µm first, then 1.008–1.102 µm
    assert 0 < violated < len(evals), [round(e.constraints["emit_x"], 3) for e in evals]
    assert list(get("CON_NAMES")) == ["emit_x", "size_x"]
    assert list(get("CON_LIMITS")) == [1.05, 1.0]
    assert list(get("CON_VALUES")) == pytest.approx([evals[-1].constraints["emit_x"], evals[-1].constraints["size_x"]])
    assert list(get("CON_VIOLATIONS")) == [violated, 0] and get("VIOLATIONS") == violated
    # one update per evaluation, stamped with its stored time: the values then, the count so far
    for i, e in enumerate(evals):
        con = _at({t: v for v, t in monitors["CON_VALUES"].updates}, e.t)
        assert list(con) == pytest.approx(list(e.constraints.values())), e.idx
        count = _at({t: v for v, t in monitors["VIOLATIONS"].updates}, e.t)
        assert count == sum(not d.feasible for d in evals[:i + 1]), e.idx
    table = by_name(ET.parse(SCREEN).getroot(), "constraints")
    served = {n: get(n) for n in ("CON_NAMES", "CON_VALUES", "CON_LIMITS", "CON_VIOLATIONS", "CON_PRIOR_W")}
    rows = run_script(table, served).rows
    assert [(r[0], float(r[2]), int(r[3])) for r in rows] == [("emit_x", 1.05, violated), ("size_x", 1.0, 0)]
    feasible = [e.objective for e in evals if e.feasible]
    best = store.run(run_id).best_objective
    assert best == (min(feasible) if feasible else None)
    if feasible:
        assert get("OBJ_BEST") == pytest.approx(best)
    assert setpoints() == pytest.approx(OPERATOR, abs=1e-12)  # end action: restore
