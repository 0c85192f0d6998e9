"""The paired speed studies run end to end and write what they measured."""

import json

from benchmarks.speed import fit_ahead, startup


def test_the_fit_ahead_study_writes_its_json_table_and_figure(tmp_path):
    out = tmp_path / "fit_ahead.json"
    assert fit_ahead.main(["--seeds", "2", "--steps", "2", "--priors", "constant", "--out", str(out)]) == 0
    results = json.loads(out.read_text())
    assert [(r["prior"], r["seed"]) for r in results["runs"]] == [("constant", 0), ("constant", 1)]
    for r in results["runs"]:
        assert len(r["step_s"]["inline"]) == len(r["step_s"]["ahead"]) == 2
        assert r["best"]["ahead"][0] == r["best"]["inline"][0]  # the same initial points
    assert "inline → ahead" in out.with_suffix(".md").read_text()
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_the_startup_benchmark_starts_both_servers_and_times_their_first_pv(tmp_path):
    out = tmp_path / "startup.json"
    assert startup.main(["--repeats", "1", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["server"] for r in rows] == ["sim-ioc", "serve"]
    assert all(0 < r["median_s"] < 60 for r in rows)
