"""The run-control status, declared once (service.daemon.status): every keyword the run loop and the runner
report is a RunStatus field, and each field that declares a PV is served as declared."""

import ast
import dataclasses
from pathlib import Path

import pytest

import service.daemon
from service.daemon.status import RunStatus

SETTERS = {"report", "_set"}  # the run's report callable and the runner's setter behind it


def status_updates() -> list[tuple[str, int, str]]:
    """(file, line, keyword) of every keyword passed to a status setter in the daemon's modules."""
    found = []
    for path in Path(service.daemon.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                if name in SETTERS:
                    found += [(path.name, node.lineno, k.arg) for k in node.keywords if k.arg]
    return found


def test_every_status_update_names_a_field():
    updates = status_updates()
    assert len(updates) > 20  # the walk found the run loop's reports
    fields = {f.name for f in dataclasses.fields(RunStatus)}
    assert [u for u in updates if u[2] not in fields] == []


def test_a_misspelled_field_is_an_error_not_a_new_attribute():
    with pytest.raises(AttributeError):
        RunStatus().stpe = 3  # type: ignore[attr-defined]


def test_each_status_pv_is_served_as_declared():
    from service.daemon.server import RunControl
    from service.daemon.status import PER_EVALUATION, SHOWN

    served = {p.pvspec.name: p.pvspec for p in RunControl._pvs_.values()}
    for field, pv in SHOWN.items():
        assert served[pv.name].read_only and served[pv.name].doc == pv.doc, field
        assert len(pv.doc) <= 40, f"{pv.name}: its .DESC would be served empty"
    assert set(PER_EVALUATION) == {"eval", "obj", "obj_best", "prior_w", "prior_r", "prior_mae", "var_values",
                                   "var_best", "con_values", "con_violations", "violations"}
