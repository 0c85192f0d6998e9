"""The run loop over the in-process simulated machine: fast, no Channel Access."""

import math
import subprocess
import sys
import time

import pytest
import yaml

from service.config import RunConfig
from service.daemon import wiring
from service.daemon.runner import Runner
from service.machine import Machine, Reading, Severity, SimMachine, SimSettings
from service.store import RunStore
from tests.service.machine.toy import Bowl

BOWL = {
    "variables": [
        {"name": "A:BCTRL", "low": -2.0, "high": 2.0, "atol": 1e-6, "max_travel": 1.5},
        {"name": "B:BCTRL", "low": -2.0, "high": 2.0, "atol": 1e-6, "max_travel": 1.5},
    ],
    "objective": {"pvs": {"y": "Y"}, "expression": "y", "direction": "minimize"},
    "prior": {"model": None},
    "initial": {"kind": "fixed", "points": [{"A:BCTRL": -1.5, "B:BCTRL": -1.0}, {"A:BCTRL": -1.0, "B:BCTRL": 0.5}]},
    "steps": 4,
    "end_action": "restore",
    "settle": {"timeout": 2.0, "poll": 0.001},
}


def wait_for(runner, states, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = runner.status()
        if st.state in states:
            return st
        time.sleep(0.01)
    raise AssertionError(f"state {runner.status().state} ({runner.status().msg}) never became {states}")


@pytest.fixture
def rig(tmp_path):
    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "bowl.yaml").write_text(yaml.safe_dump(BOWL))
    machine = SimMachine(Bowl(), clock=time.monotonic)
    machine.write({"A:BCTRL": 0.3, "B:BCTRL": -0.2}, "operator's setting")
    runner = Runner(RunStore(tmp_path / "runs.sqlite"), configs, lambda: machine)
    runner.start()
    yield runner, machine, configs
    runner.close()


def test_start_runs_to_done_improves_stores_everything_and_restores(rig):
    runner, machine, _ = rig
    ok, msg = runner.command("START", "bowl")
    assert ok and msg.startswith("run ") and msg.endswith(": started")
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    run = runner.store.run()
    evals = runner.store.evaluations(run.id)
    assert [e.kind for e in evals] == ["initial"] * 2 + ["step"] * 4 and run.status == "done"
    assert min(e.objective for e in evals[2:]) < min(e.objective for e in evals[:2])
    assert st.obj_best == min(e.objective for e in evals) and st.step == 4
    assert runner.store.snapshot(run.id) == {"A:BCTRL": 0.3, "B:BCTRL": -0.2}
    assert machine.read(["A:BCTRL", "B:BCTRL"]) == {
        "A:BCTRL": Reading(0.3, timestamp=pytest.approx(time.time(), abs=5)),
        "B:BCTRL": Reading(-0.2, timestamp=pytest.approx(time.time(), abs=5)),
    }
    writes = runner.store.writes(run.id)
    assert (
        writes[0].old == 0.3
        and writes[0].reason.startswith("initial point")
        and writes[-1].reason.startswith("end action")
    )
    assert all(abs(w.new - w.old) <= 1.5 for w in writes)
    assert all(e.timings["total"] >= e.timings["settle"] for e in evals)
    # the runner holds no machine but through a guard (and none at all between runs)
    assert not [v for v in vars(runner).values() if isinstance(v, Machine)]


def test_commands_at_the_wrong_time_are_refused_with_a_reason(rig):
    runner, machine, configs = rig
    assert runner.command("STOP") == (False, "STOP refused: no run to stop (state IDLE)")
    ok, msg = runner.command("START", "nope")
    assert not ok and "no run config 'nope'" in msg and "bowl" in msg
    ok, msg = runner.command("START", "../etc/passwd")
    assert not ok and "not a path" in msg
    bad = dict(BOWL, steps=-1, objective={**BOWL["objective"], "expression": "y +"})
    (configs / "bad.yaml").write_text(yaml.safe_dump(bad))
    ok, msg = runner.command("START", "bad")
    assert not ok and "objective" in msg and "steps" in msg
    assert runner.status().cmd_seq == 0 and machine.writes == 1  # the fixture's own write only


def test_persistent_nan_faults_without_feeding_the_engine(rig):
    runner, machine, _ = rig
    machine.faults.forced["Y"] = Reading(math.nan)
    assert runner.command("START", "bowl")[0]
    wait_for(runner, {"FAULT"})
    time.sleep(0.2)
    st = runner.status()
    assert "unusable samples" in st.msg and "snapshot restored" in st.msg
    assert runner.store.evaluations(runner.store.run().id) == []
    assert machine.read(["A:BCTRL"])["A:BCTRL"].value == 0.3


def test_major_alarm_faults_and_restores(rig):
    runner, machine, _ = rig
    machine.faults.forced["Y"] = Reading(1.0, Severity.MAJOR)
    assert runner.command("START", "bowl")[0]
    st = wait_for(runner, {"FAULT"})
    time.sleep(0.2)
    st = runner.status()
    assert "MAJOR alarm on Y" in st.msg and "snapshot restored" in st.msg
    assert machine.read(["A:BCTRL"])["A:BCTRL"].value == 0.3


def test_a_command_just_after_a_run_ends_waits_for_it_to_let_go_of_the_machine(rig, monkeypatch):
    """A run shows IDLE before its machine is closed: a RESUME in between is accepted, not refused as busy."""
    runner, machine, _ = rig
    close = machine.close

    def slow_close():
        time.sleep(0.5)
        close()

    monkeypatch.setattr(machine, "close", slow_close)
    machine.settings = SimSettings(slew=0.5)  # slow enough to abort while settling
    assert runner.command("START", "bowl")[0]
    wait_for(runner, {"RUNNING"})
    assert runner.command("ABORT")[0]
    wait_for(runner, {"IDLE"})
    machine.settings = SimSettings()
    ok, msg = runner.command("RESUME")
    assert ok, msg
    assert wait_for(runner, {"DONE", "FAULT"}).state == "DONE"


def test_abort_restores_and_resume_continues_the_stored_run(rig):
    runner, machine, _ = rig
    machine.settings = SimSettings(slew=0.5)  # 2 kG/s: slow enough to abort while settling
    assert runner.command("START", "bowl")[0]
    wait_for(runner, {"RUNNING"})
    time.sleep(0.2)
    assert runner.command("ABORT")[0]
    st = wait_for(runner, {"IDLE"})
    assert "snapshot restored" in st.msg
    assert machine.read(["A:BCTRL", "B:BCTRL"])["B:BCTRL"].value == -0.2
    run = runner.store.run()
    assert run.status == "aborted"
    before = len(runner.store.evaluations(run.id))
    machine.settings = SimSettings()
    assert runner.command("RESUME")[0]
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    evals = runner.store.evaluations(run.id)
    assert len(evals) > before and evals[-1].step == 4 and [e.idx for e in evals] == list(range(len(evals)))


def test_dry_run_writes_nothing(rig):
    runner, machine, _ = rig
    assert runner.set_dry_run(True)[0]
    assert runner.command("START", "bowl")[0]
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    run = runner.store.run()
    assert machine.writes == 1 and run.dry_run
    assert all(w.dry_run for w in runner.store.writes(run.id))
    assert not any(e.observed for e in runner.store.evaluations(run.id))


def test_online_recalibration_swaps_in_a_refitted_prior(tmp_path):
    import torch

    from models.amis import AmisSimulator
    from models.io import load_shipped
    from service.config import RunConfig
    from service.daemon.wiring import objective_prior

    quads = [f"AMIS:Q{i}:CURRENT" for i in range(1, 6)]
    amis = {
        "variables": [{"name": q, "low": 0.0, "high": 100.0, "atol": 1e-6, "max_travel": 35.0} for q in quads],
        "objective": {"pvs": {"t": "transmission"}, "expression": "t", "direction": "maximize"},
        "prior": {"model": "amis_14N", "recalibrate_every": 2},
        "acquisition": {"kind": "ucb", "beta": 2.0},
        "initial": {"kind": "random", "n": 2, "seed": 1},
        "steps": 2,
    }
    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "amis.yaml").write_text(yaml.safe_dump(amis))
    machine = SimMachine(AmisSimulator(species="16O"))  # the 14N prior meets a 16O beam
    runner = Runner(RunStore(tmp_path / "runs.sqlite"), configs, lambda: machine)
    runner.start()
    try:
        assert runner.command("START", "amis")[0]
        st = wait_for(runner, {"DONE", "FAULT"}, timeout=120)
        assert st.state == "DONE", st.msg
    finally:
        runner.close()
    evals = runner.store.evaluations(runner.store.run().id)
    assert len(evals) == 4
    cfg = RunConfig.model_validate(amis)
    nominal = objective_prior(cfg, load_shipped("amis_14N"))
    with torch.no_grad():
        before = [float(nominal(torch.tensor([[e.x[q] for q in quads]], dtype=torch.float64))) for e in evals]
    # the first two predictions come from the shipped prior; after the refit at 2 points they differ
    assert [e.prior_prediction for e in evals[:2]] == pytest.approx(before[:2], rel=1e-9)
    assert all(abs(e.prior_prediction - b) > 1e-6 for e, b in zip(evals[2:], before[2:]))


def test_stop_finishes_the_evaluation_under_way_then_applies_the_end_action(rig):
    runner, machine, _ = rig
    machine.settings = SimSettings(slew=1.0)  # 4 kG/s
    assert runner.command("START", "bowl")[0]
    wait_for(runner, {"RUNNING"})
    assert runner.command("STOP") == (True, "stopping after the evaluation under way")
    assert runner.command("START", "bowl")[0] is False  # busy
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE" and "stopped" in st.msg and "snapshot restored" in st.msg
    run = runner.store.run()
    evals = runner.store.evaluations(run.id)
    assert run.status == "stopped" and 1 <= len(evals) < 6
    assert all(e.objective is not None for e in evals)  # the interrupted one was finished, not dropped
    assert machine.read(["B:BCTRL"])["B:BCTRL"].value == -0.2


def recorded(runner, timeout=10.0):
    """The latest run once the store has its outcome (the state is reported first, the store follows)."""
    t0 = time.monotonic()
    while (run := runner.store.run()).status == "running" and time.monotonic() - t0 < timeout:
        time.sleep(0.01)
    return run


def run_to_done(runner, config, **kw):
    ok, msg = runner.command("START", config, **kw)  # decided once the run has passed its checks
    assert ok, msg
    st = wait_for(runner, {"DONE", "FAULT", "IDLE"})
    assert st.state == "DONE", st.msg
    return recorded(runner), st


def test_a_run_seeded_from_an_earlier_one_starts_from_its_data_inside_the_bounds(rig):
    runner, machine, configs = rig
    first, _ = run_to_done(runner, "bowl")
    earlier = runner.store.evaluations(first.id)
    # The same variables, A narrowed: the earlier points with A < -1.2 fall outside and are dropped.
    narrow = {**BOWL, "variables": [{**BOWL["variables"][0], "low": -1.2}, BOWL["variables"][1]],
              "initial": {"kind": "from_run", "run": first.id[:12]}, "steps": 2}
    (configs / "narrow.yaml").write_text(yaml.safe_dump(narrow))
    outside = sum(e.x["A:BCTRL"] < -1.2 for e in earlier)
    assert 0 < outside < len(earlier)
    second, _ = run_to_done(runner, "narrow")
    started = runner.store.events(second.id)[0]
    assert started.kind == "started" and started.message == (
        f"seeded with {len(earlier) - outside} evaluations of run {first.id} ({outside} outside the bounds dropped)"
    )
    stored = yaml.safe_load(second.config_yaml)
    assert stored["initial"] == {**stored["initial"], "kind": "from_run", "run": first.id}  # the full id
    evals = runner.store.evaluations(second.id)
    writes = runner.store.writes(second.id)
    # No write for the seed data: the current point is measured where the machine stands, then the steps.
    assert [e.kind for e in evals] == ["initial", "step", "step"]
    assert evals[0].x == {"A:BCTRL": 0.3, "B:BCTRL": -0.2} and writes[0].reason == "step 1"
    # The engine's first suggestion is the one made from exactly the kept seed data and the current point.
    cfg = RunConfig.model_validate(stored)
    kept = [(e.x, e.objective) for e in earlier if e.x["A:BCTRL"] >= -1.2]
    engine = wiring.engine_of(cfg, None, kept)
    engine.observe(evals[0].x, evals[0].objective)
    assert engine.suggest() == pytest.approx(evals[1].x, abs=1e-12)


def test_a_run_seeded_from_xopt_data_takes_the_rows_inside_the_bounds_and_writes_nothing_for_them(rig):
    runner, _, configs = rig
    first, _ = run_to_done(runner, "bowl")
    r = subprocess.run([sys.executable, "-m", "service.cli", "runs", "--store", str(runner.store.path), "export",
                        first.id, "--format", "xopt", "--out", str(configs / "data.csv")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = (configs / "data.csv").read_text().splitlines()
    assert rows[0] == "A:BCTRL,B:BCTRL,objective,Y"  # Xopt's columns: the VOCS's names
    (configs / "data.csv").write_text("\n".join([rows[0] + ",xopt_error", *(f"{r},False" for r in rows[1:]),
                                                  "0.1,0.1,,,False", "0.2,0.2,9.0,9.0,True"]) + "\n")
    narrow = {**BOWL, "variables": [{**BOWL["variables"][0], "low": -1.2}, BOWL["variables"][1]],
              "initial": {"kind": "from_file", "file": "data.csv"}, "steps": 1}
    (configs / "from_file.yaml").write_text(yaml.safe_dump(narrow))
    earlier = runner.store.evaluations(first.id)
    outside = sum(e.x["A:BCTRL"] < -1.2 for e in earlier)
    second, _ = run_to_done(runner, "from_file")
    assert runner.store.events(second.id)[0].message == (  # the empty and the failed row are not evaluations
        f"seeded with {len(earlier) - outside} evaluations of file data.csv ({outside} outside the bounds dropped)")
    evals = runner.store.evaluations(second.id)
    assert [e.kind for e in evals] == ["initial", "step"] and runner.store.writes(second.id)[0].reason == "step 1"
    cfg = RunConfig.model_validate(yaml.safe_load(second.config_yaml))
    engine = wiring.engine_of(cfg, None, [(e.x, e.objective) for e in earlier if e.x["A:BCTRL"] >= -1.2])
    engine.observe(evals[0].x, evals[0].objective)
    assert engine.suggest() == pytest.approx(evals[1].x, abs=1e-12)  # the file's data, exactly
    (configs / "other.yaml").write_text(yaml.safe_dump({**narrow, "objective": {**BOWL["objective"], "name": "f"}}))
    ok, msg = runner.command("START", "other")
    assert not ok and msg.startswith("START refused: initial.file: data.csv has no column 'f' (its columns: ")


def test_seed_run_replaces_the_configs_initial_points_and_bad_seeds_are_refused(rig):
    runner, machine, configs = rig
    first, _ = run_to_done(runner, "bowl")
    second, _ = run_to_done(runner, "bowl", seed_run=f" {first.id[:15]} ")  # as typed into SEED_RUN
    assert yaml.safe_load(second.config_yaml)["initial"]["run"] == first.id
    assert [e.kind for e in runner.store.evaluations(second.id)] == ["initial"] + ["step"] * 4
    n_runs, seq = len(runner.store.runs()), runner.status().cmd_seq
    other = {**BOWL, "variables": [BOWL["variables"][0]], "initial": {"kind": "current"}}
    (configs / "other.yaml").write_text(yaml.safe_dump(other))
    ok, msg = runner.command("START", "other", seed_run=first.id)
    # refused when the run starts, before it reads or writes a PV
    tuned_other = f"initial.run: run {first.id} tuned other variables (A:BCTRL, B:BCTRL)"
    assert not ok and msg == f"START refused: {tuned_other}; nothing was written"
    ok, msg = runner.command("START", "bowl", seed_run="nope")
    assert not ok and msg == "START refused: initial.run: no run 'nope'; nothing was written"
    away = {**BOWL, "variables": [{**v, "low": 1.9} for v in BOWL["variables"]]}
    (configs / "away.yaml").write_text(yaml.safe_dump({**away, "initial": {"kind": "current"}}))
    ok, msg = runner.command("START", "away", seed_run=first.id)
    assert not ok and "has no measured evaluation inside the bounds (6 outside)" in msg
    assert len(runner.store.runs()) == n_runs and runner.status().cmd_seq == seq


def test_resuming_a_seeded_run_rebuilds_the_engine_from_the_seed_and_its_own_data(rig):
    runner, machine, configs = rig
    first, _ = run_to_done(runner, "bowl")
    machine.settings = SimSettings(slew=0.5)
    assert runner.command("START", "bowl", seed_run=first.id)[0]
    wait_for(runner, {"RUNNING"})
    while runner.status().eval < 1:  # the current point is measured; step 1 moves slowly
        time.sleep(0.01)
    assert runner.command("ABORT")[0]
    wait_for(runner, {"IDLE"})
    machine.settings = SimSettings()
    second = recorded(runner)
    own = [(e.x, e.objective) for e in runner.store.evaluations(second.id)]
    assert runner.command("RESUME")[0]
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    recorded(runner)
    events = runner.store.events(second.id)
    assert [e.kind for e in events] == ["started", "aborted", "running", "done"]
    assert events[0].message == f"seeded with 6 evaluations of run {first.id}"
    # After RESUME the engine holds the seed data, then the run's own: its next suggestion is that engine's.
    cfg = RunConfig.model_validate(yaml.safe_load(second.config_yaml))
    seed = [(e.x, e.objective) for e in runner.store.evaluations(first.id)]
    resumed = runner.store.evaluations(second.id)[len(own)]
    assert wiring.engine_of(cfg, None, seed + own).suggest() == pytest.approx(resumed.x, abs=1e-12)


# NEG = -y must stay above -5 (y < 5): the first initial point (y 10.25) violates it, the second (4.25) holds
NEG_ABOVE = {"name": "neg", "pv": "NEG", "above": -5.0}


def test_constraints_are_measured_stored_counted_and_best_seen_is_feasible_only(rig):
    runner, machine, configs = rig
    (configs / "con.yaml").write_text(yaml.safe_dump({**BOWL, "constraints": [NEG_ABOVE]}))
    run, st = run_to_done(runner, "con")
    evals = runner.store.evaluations(run.id)
    assert [e.constraints["neg"] for e in evals] == pytest.approx([-e.objective for e in evals])
    assert [e.held["neg"] for e in evals] == [e.objective < 5.0 for e in evals]
    assert not evals[0].feasible and evals[1].feasible
    assert all(set(e.constraint_priors["neg"]) == {"prior_w", "prior_r", "prior_mae"} for e in evals)
    assert all(e.constraint_priors["neg"]["prior_r"] is None for e in evals)  # a constant prior: no correlation
    assert "constraint violated: neg = -10.25 (must stay above -5)" in evals[0].flags
    n_violated = sum(not e.feasible for e in evals)
    assert st.con_names == ["neg"] and st.con_limits == [-5.0] and st.violations == n_violated
    assert st.con_violations == [float(n_violated)] and st.con_values == pytest.approx([-evals[-1].objective])
    feasible = [e.objective for e in evals if e.feasible]
    assert run.best_objective == st.obj_best == min(feasible)
    assert machine.read(["A:BCTRL"])["A:BCTRL"].value == 0.3  # a non-critical violation: the run went on


def test_a_run_without_a_feasible_point_says_so(rig):
    runner, _, configs = rig
    (configs / "never.yaml").write_text(yaml.safe_dump({**BOWL, "constraints": [{**NEG_ABOVE, "above": 100.0}]}))
    run, st = run_to_done(runner, "never")
    assert run.best_objective is None
    assert "no feasible point" in st.msg and "nan" not in st.msg, st.msg


def test_a_critical_constraint_violation_ends_the_run_and_restores_the_snapshot(rig):
    runner, machine, configs = rig
    (configs / "crit.yaml").write_text(yaml.safe_dump({**BOWL, "constraints": [{**NEG_ABOVE, "critical": True}]}))
    assert runner.command("START", "crit")[0]
    st = wait_for(runner, {"FAULT"})
    time.sleep(0.2)
    st = runner.status()
    assert "critical constraint neg = -10.25 (must stay above -5)" in st.msg and "snapshot restored" in st.msg
    run = runner.store.run()
    (e,) = runner.store.evaluations(run.id)  # stored, then the run ended: no second point was written
    assert e.held == {"neg": False} and run.status == "fault" and st.violations == 1
    assert machine.read(["A:BCTRL", "B:BCTRL"]) == {
        "A:BCTRL": Reading(0.3, timestamp=pytest.approx(time.time(), abs=5)),
        "B:BCTRL": Reading(-0.2, timestamp=pytest.approx(time.time(), abs=5)),
    }
    assert [w.reason for w in runner.store.writes(run.id)][-1].startswith("fault: restore snapshot")


def test_a_resumed_constrained_run_counts_its_earlier_violations_and_rebuilds_the_constraint_model(rig):
    runner, machine, configs = rig
    (configs / "con.yaml").write_text(yaml.safe_dump({**BOWL, "constraints": [NEG_ABOVE]}))
    machine.settings = SimSettings(slew=0.5)
    assert runner.command("START", "con")[0]
    while len(runner.store.evaluations(runner.store.run().id)) < 1:  # the violating first initial point
        time.sleep(0.01)
    assert runner.command("ABORT")[0]
    wait_for(runner, {"IDLE"})
    run = runner.store.run()
    before = runner.store.evaluations(run.id)
    assert not before[0].feasible
    machine.settings = SimSettings()
    assert runner.command("RESUME")[0]
    st = wait_for(runner, {"DONE", "FAULT"})
    assert st.state == "DONE", st.msg
    evals = runner.store.evaluations(run.id)
    assert len(evals) > len(before) and st.violations == sum(not e.feasible for e in evals)
    assert st.obj_best == min(e.objective for e in evals if e.feasible)
    assert all(e.observed for e in evals[len(before):])  # the rebuilt engine took every constraint value
