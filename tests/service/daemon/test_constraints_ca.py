"""Constraints end to end: the daemon measures them on the simulated injector IOC over Channel Access,
stores them per evaluation and serves their values, limits and violation counts as PVs."""

import pytest
import yaml

from service.store import RunStore
from tests.service.daemon.conftest import OPERATOR, SMALL, get, msg, setpoints, wait_state
from tests.service.daemon.test_ca import start

pytestmark = pytest.mark.timeout(180)

CONSTRAINTS = [
    {"name": "emit_x", "pvs": {"ex": "norm_emit_x"}, "expression": "ex * 1e6", "below": 0.9},  # µm
    {"name": "size_x", "pv": "OTRS:IN20:571:XRMS", "above": 1.0},  # µm: always holds on this machine
]


def test_constraint_values_limits_and_violations_are_served_and_stored(machine, configs, store_path):
    (configs / "constrained.yaml").write_text(yaml.safe_dump({**SMALL, "constraints": CONSTRAINTS}))
    run_id = start("constrained", store_path)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    store = RunStore(store_path)
    evals = store.evaluations(run_id)
    assert len(evals) == 2 + 5
    for e in evals:
        assert e.constraints["emit_x"] == pytest.approx(e.channel_values["norm_emit_x"] * 1e6)
        assert e.constraints["size_x"] == e.channel_values["OTRS:IN20:571:XRMS"]
        assert e.held == {"emit_x": e.constraints["emit_x"] < 0.9, "size_x": True}
    violated = sum(not e.held["emit_x"] for e in evals)
    assert list(get("CON_NAMES")) == ["emit_x", "size_x"]
    assert list(get("CON_LIMITS")) == [0.9, 1.0]
    assert list(get("CON_VALUES")) == pytest.approx([evals[-1].constraints["emit_x"], evals[-1].constraints["size_x"]])
    assert list(get("CON_VIOLATIONS")) == [violated, 0] and get("VIOLATIONS") == violated
    feasible = [e.objective for e in evals if e.feasible]
    best = store.run(run_id).best_objective
    assert best == (min(feasible) if feasible else None)
    if feasible:
        assert get("OBJ_BEST") == pytest.approx(best)
    assert setpoints() == pytest.approx(OPERATOR, abs=1e-12)  # end action: restore
