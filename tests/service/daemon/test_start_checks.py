"""What START checks before the first write, in-process: the setpoints' drive limits, the prior model's
trust rules, RUN_ID after a refusal; and the lab's lume-torch model as the machine and as the prior."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml
from structlog.testing import capture_logs

from models.io import load_model
from service.daemon.runner import Runner
from service.machine import SimMachine
from service.store import RunStore
from tests.lab_model import Q1, Q2, SIGMA, make_lab_model
from tests.service.daemon.test_runner import BOWL, wait_for
from tests.service.machine.toy import Bowl


@pytest.fixture
def bowl(tmp_path):
    """The Bowl machine (A, B: drive limits ±2) behind a runner, with the configs folder to write into."""
    configs = tmp_path / "configs"
    configs.mkdir()
    machine = SimMachine(Bowl(), clock=time.monotonic)
    machine.write({"A:BCTRL": 0.3, "B:BCTRL": -0.2}, "operator's setting")
    runner = Runner(RunStore(tmp_path / "runs.sqlite"), configs, lambda: machine)
    runner.start()
    yield runner, machine, configs
    runner.close()


def wide(**changes) -> dict:
    """BOWL with A's box reaching past its drive limit (-2)."""
    variables = [{**BOWL["variables"][0], "low": -2.5}, BOWL["variables"][1]]
    return {**BOWL, "variables": variables, **changes}


def test_a_box_outside_the_drive_limits_is_refused_naming_the_variable_and_run_id_is_cleared(bowl):
    runner, machine, configs = bowl
    (configs / "bowl.yaml").write_text(yaml.safe_dump(BOWL))
    (configs / "wide.yaml").write_text(yaml.safe_dump(wide()))
    assert runner.command("START", "bowl")[0]
    done = wait_for(runner, {"DONE", "FAULT"})
    assert done.state == "DONE" and done.run_id, done.msg
    writes = machine.writes
    accepted, why = runner.command("START", "wide")  # answered once the checks are done
    assert not accepted and why == runner.status().last_refusal
    st = wait_for(runner, {"IDLE"})
    assert st.msg.startswith("START refused: variables outside their setpoints' drive limits: A:BCTRL [-2.5, 2] "
                             "leaves [-2, 2]") and "drive_limits: clip" in st.msg and "nothing was written" in st.msg
    assert st.run_id == ""  # not the previous run's id: no client may attribute this START to it
    assert machine.writes == writes and len(runner.store.runs()) == 1


def test_a_refusal_is_logged_as_a_warning_with_its_reason_and_no_traceback(bowl):
    runner, _, configs = bowl
    (configs / "wide.yaml").write_text(yaml.safe_dump(wide()))
    with capture_logs() as logs:
        assert not runner.command("START", "wide")[0]
    (refused,) = [entry for entry in logs if entry["event"] == "start refused"]
    assert refused["log_level"] == "warning" and "A:BCTRL [-2.5, 2]" in refused["reason"]
    assert "exc_info" not in refused


def test_drive_limits_clip_narrows_the_box_and_says_so(bowl):
    runner, machine, configs = bowl
    (configs / "clip.yaml").write_text(yaml.safe_dump(wide(drive_limits="clip")))
    assert runner.command("START", "clip")[0]
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    run = runner.store.run()
    stored = yaml.safe_load(run.config_yaml)
    assert stored["variables"][0]["low"] == -2.0 and stored["variables"][1]["low"] == -2.0  # A clipped, B as it was
    assert all(-2.0 <= w.new <= 2.0 for w in runner.store.writes(run.id))


def test_a_clipped_box_must_still_hold_the_initial_points(bowl):
    runner, _, configs = bowl
    points = [{"A:BCTRL": -2.3, "B:BCTRL": 0.0}]
    (configs / "clip.yaml").write_text(yaml.safe_dump(wide(drive_limits="clip", initial={"kind": "fixed",
                                                                                        "points": points})))
    assert not runner.command("START", "clip")[0]
    st = wait_for(runner, {"IDLE"})
    assert "initial.points[0]: A:BCTRL = -2.3 outside its bounds [-2.0, 2.0]" in st.msg, st.msg


# --- the lab's model (lume-torch, pickled) as the machine and as the prior --------------------------


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Path:
    _, path = make_lab_model(tmp_path_factory.mktemp("lab") / "lab")
    return path


LAB_RUN = {
    "variables": [
        {"name": Q1, "unit": "A", "low": -2.5, "high": 2.5, "atol": 1e-6, "max_travel": 3.0},
        {"name": Q2, "unit": "A", "low": -2.5, "high": 2.5, "atol": 1e-6, "max_travel": 3.0},
    ],
    "objective": {"pvs": {"s": SIGMA}, "expression": "s", "direction": "minimize"},
    "initial": {"kind": "current"},
    "steps": 4,
    "settle": {"timeout": 2.0, "poll": 0.001},
}


def lab_runner(tmp_path, lab: Path, prior: dict, trusted: list[Path]) -> Runner:
    configs = tmp_path / "configs"
    configs.mkdir(exist_ok=True)
    (configs / "lab.yaml").write_text(yaml.safe_dump({**LAB_RUN, "prior": prior}))
    machine = SimMachine(load_model(lab, trust=True), clock=time.monotonic)  # the machine is the lab's model
    runner = Runner(RunStore(tmp_path / "runs.sqlite"), configs, lambda: machine, trusted_models=trusted)
    runner.start()
    return runner


def test_the_lab_model_as_machine_and_prior_named_by_a_path_beside_the_config(tmp_path, lab):
    relative = Path("..") / lab.relative_to(lab.parents[1])  # configs/../lab/model_config.yaml: copy it there
    (tmp_path / "lab").symlink_to(lab.parent)
    runner = lab_runner(tmp_path, lab, {"model": str(relative), "trust": True}, trusted=[lab.parent])
    try:
        assert runner.command("START", "lab")[0]
        st = wait_for(runner, {"DONE", "FAULT", "IDLE"})
    finally:
        runner.close()
    assert st.state == "DONE", st.msg
    run = runner.store.run()
    evals = runner.store.evaluations(run.id)
    assert all(e.prior_prediction is not None for e in evals)  # the prior is the lab's model
    assert run.best_objective < evals[0].objective  # the defaults (Q1 -2, Q2 2) are far from the bowl's minimum
    stored = yaml.safe_load(run.config_yaml)["prior"]["model"]
    assert Path(stored).is_absolute() and Path(stored).resolve() == lab.resolve()  # a RESUME finds it from anywhere


@pytest.mark.parametrize(
    "trust, trusted, words",
    [
        (False, "lab", ["prior.model: ", "--trust-model", "prior.trust: true"]),
        (True, None, ["prior.trust is set, but no trusted model folder is given"]),
        (True, "elsewhere", ["prior.trust is set, but 3 of the files to unpickle lie outside the trusted model"]),
    ],
)
def test_the_trust_rules_refuse_a_pickled_prior_saying_which(tmp_path, lab, trust, trusted, words):
    (tmp_path / "elsewhere").mkdir()
    folders = [] if trusted is None else [lab.parent if trusted == "lab" else tmp_path / "elsewhere"]
    runner = lab_runner(tmp_path, lab, {"model": str(lab), "trust": trust}, trusted=folders)
    try:
        assert not runner.command("START", "lab")[0]
        st = wait_for(runner, {"IDLE", "DONE", "FAULT"})
    finally:
        runner.close()
    assert st.state == "IDLE" and st.msg.startswith("START refused: prior.model: "), st.msg
    assert all(w in st.msg for w in words), st.msg
    assert runner.store.runs() == []
