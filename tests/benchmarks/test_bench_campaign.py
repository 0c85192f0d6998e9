"""The campaign machinery end to end (engine, shipped models, Dask), and one statistical claim."""

from __future__ import annotations

import json

import numpy as np
import pytest
from structlog.testing import capture_logs

from benchmarks.campaign.report import write_campaign
from benchmarks.campaign.runner import _world, run_campaign
from benchmarks.campaign.scenarios import get_scenario

pytestmark = pytest.mark.timeout(240)


def test_smoke_campaign_on_a_local_cluster(tmp_path):
    scenario = get_scenario("amis-transfer")
    arms = ["constant prior", "14N prior"]
    results = run_campaign(scenario, runs=2, steps=4, arms=arms, workers=1, progress=False)
    assert [r.get("error") for r in results] == [None] * 4
    assert [(r["arm"], r["run"]) for r in results] == [(a, i) for a in arms for i in range(2)]
    for r in results:
        assert len(r["best"]) == 5 and len(r["prior_w"]) == 4 and len(r["y"]) == r["n_initial"] + 4
        assert np.all(np.diff(r["best"]) >= 0), "best seen of a maximisation never gets worse"
    for run in range(2):  # common random numbers: every arm starts from the same initial points
        starts = [r["x"][: r["n_initial"]] for r in results if r["run"] == run]
        assert starts[0] == starts[1]

    config = {"runs": 2, "steps": 4, "arms": arms, "seed": 0, "workers": 1, "scheduler": "LocalCluster"}
    paths = write_campaign(scenario, _world(scenario.name), results, config, wall_s=1.0, out=tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert doc["config"]["runs"] == 2 and doc["versions"]["torch"] and doc["machine"]["cpu_count"]
    assert [row["arm"] for row in doc["summary"]] == arms
    assert "r" not in doc["summary"][0] and -1 <= doc["summary"][1]["r"] <= 1 and doc["summary"][1]["mae"] > 0
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = paths["md"].read_text()
    assert all(f"| {a} |" in table for a in arms) and "best @ 4: median [5–95 %]" in table
    assert "p Wilcoxon" in table and "| 14N prior | 2/2" in table


def test_an_interrupted_campaign_keeps_the_runs_every_arm_finished(monkeypatch):
    from benchmarks.campaign import runner

    real_task, calls = runner.run_task, []

    def interrupted_at_the_fourth(*args):
        calls.append(args[1:3])
        if len(calls) == 4:  # (arm, run) 0/0, 1/0, 0/1, then Ctrl-C during the second arm's run 1
            raise KeyboardInterrupt
        return real_task(*args)

    monkeypatch.setattr(runner, "run_task", interrupted_at_the_fourth)
    arms = ["constant prior", "14N prior"]
    runner._quiet_worker()  # its logging set-up first, or it would replace capture_logs' own
    with capture_logs() as logs:
        results = run_campaign(get_scenario("amis-transfer"), runs=3, steps=1, arms=arms, workers=0, progress=False)
    assert [(r["arm"], r["run"]) for r in results] == [(a, 0) for a in arms]
    assert [e["kept_runs"] for e in logs if e["event"] == "campaign interrupted"] == [1]


def test_the_14N_prior_beats_the_constant_prior_at_step_5_on_16O():
    """The paper's ATLAS result. Measured on the 30-run campaign (benchmarks/results/amis-transfer):
    best transmission at step 5 was 0.76-0.82 (5-95 %) with the 14N prior and 0.001-0.046 with the
    constant prior, the prior ahead in 30 of 30 runs; the thresholds below leave a wide margin."""
    scenario = get_scenario("amis-transfer")
    results = run_campaign(scenario, runs=3, steps=5, arms=["constant prior", "14N prior"], workers=0,
                           progress=False)
    at_5 = {arm: [r["best"][5] for r in results if r["arm"] == arm] for arm in ("constant prior", "14N prior")}
    assert max(at_5["constant prior"]) < 0.25, at_5
    assert min(at_5["14N prior"]) > 0.5, at_5


def test_injector_worlds_are_built_as_documented():
    from benchmarks.campaign.report import prior_accuracy

    recovery = _world("recovery")
    assert len(recovery.variable_names) == 13  # the paper's range table: charge and cavity amplitudes pinned
    assert "CAMR:IN20:186:R_DIST" in recovery.variable_names
    assert "FBCK:BCI0:1:CHRG_S" not in recovery.variable_names
    candidates = recovery.notes["recovery_candidates_r"]
    assert recovery.notes["worst_prior"] == min(candidates, key=candidates.get)
    assert (recovery.initial_points(1) == recovery.initial_points(1)).all()
    assert not (recovery.initial_points(1) == recovery.initial_points(2)).all()

    ideal = prior_accuracy(_world("imperfect-priors"), get_scenario("imperfect-priors").arm("ideal prior"))
    assert ideal["r"] == pytest.approx(1.0) and ideal["mae"] == pytest.approx(0.0, abs=1e-12)

    machine = _world("sim-to-machine")
    assert len(machine.variable_names) == 9
    assert (machine.initial_points(1) == machine.initial_points(2)).all()  # the same 3 starts every run
    nominal = get_scenario("sim-to-machine").arm("NN prior (nominal)")
    accuracy = prior_accuracy(machine, nominal)
    assert 0.5 < accuracy["r"] < 0.99 and accuracy["mae"] > 0.1  # informative, but not the machine


def test_a_campaign_runs_on_a_separately_started_scheduler_and_workers(tmp_path):
    """What a campaign of the paper's size is run on: `dask scheduler` and `dask worker` processes
    (here two, on loopback), addressed with --scheduler."""
    import os
    import subprocess
    import sys
    import time

    from service.ca_server import free_port

    port = free_port()
    dask = [sys.executable, "-m", "dask"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              **quiet)]
    address = f"tcp://127.0.0.1:{port}"
    procs += [subprocess.Popen([*dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                                "--host", "127.0.0.1"], **quiet) for _ in range(2)]
    try:
        from distributed import Client

        with Client(address, timeout=60) as client:
            t0 = time.monotonic()
            while len(client.scheduler_info()["workers"]) < 2:
                assert time.monotonic() - t0 < 120, "the workers did not join"
                time.sleep(0.5)
        scenario = get_scenario("amis-transfer")
        results = run_campaign(scenario, runs=2, steps=2, arms=["constant prior", "14N prior"], scheduler=address,
                               progress=False)
        assert [r.get("error") for r in results] == [None] * 4
        assert {len(r["best"]) for r in results} == {3}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)


def test_a_large_campaign_document_is_written_gzipped_and_read_back(tmp_path, monkeypatch):
    from benchmarks.campaign import report

    document = {"summary": [], "runs": [{"arm": "a", "run": 0, "x": [[1.234567891, -2.0]], "best": [0.5],
                                         "lengthscales": [None, [0.123456, 4567.8]]}]}
    monkeypatch.setattr(report, "GZIP_ABOVE", 10)
    assert report.save_campaign(document, tmp_path).name == "results.json.gz"
    saved = report.load_campaign(tmp_path)["runs"][0]
    assert saved["x"] == [[1.234568, -2.0]]  # 7 significant digits
    assert saved["lengthscales"] == [None, [0.123, 4570.0]]  # 3
    monkeypatch.setattr(report, "GZIP_ABOVE", 10_000)
    assert report.save_campaign(document, tmp_path).name == "results.json"
    assert not (tmp_path / "results.json.gz").exists() and report.load_campaign(tmp_path)["runs"][0]["best"] == [0.5]
