"""`heron bench constrained`: the limit from the landscape, feasible bookkeeping, a run of each arm, the report."""

from __future__ import annotations

import json

import pytest

from benchmarks import constrained

pytestmark = pytest.mark.timeout(300)


def test_best_feasible_skips_violating_points_and_is_none_until_one_holds():
    ys, held = [5.0, 1.0, 3.0, 2.0, 0.5], [False, False, True, True, False]
    assert constrained.best_feasible(ys, held) == [None, None, 3.0, 2.0, 2.0]


def test_the_limit_excludes_half_of_the_best_region():
    land = constrained.landscape()
    assert land["infeasible_in_best_region"] == pytest.approx(constrained.INFEASIBLE_FRACTION, abs=0.01)
    assert land["best_feasible_f_sampled"] >= land["best_f_sampled"]


def test_a_small_campaign_runs_both_arms_on_shared_seeds_and_reports(tmp_path):
    results = constrained.run_campaign(runs=1, steps=2, workers=0)
    assert [r.get("error") for r in results] == [None, None]
    assert [r["arm"] for r in results] == [a.label for a in constrained.ARMS]
    limit = constrained.landscape()["limit_um"]
    for r in results:
        assert len(r["y"]) == constrained.N_INITIAL + 2 and r["held"] == [c < limit for c in r["emit_x"]]
        assert r["violations"] == sum(not h for h in r["held"][constrained.N_INITIAL:])
    assert results[0]["y"][:constrained.N_INITIAL] == results[1]["y"][:constrained.N_INITIAL]  # same seed, start
    assert results[0]["constraint_r"] is None and results[1]["constraint_r"] is not None  # constant vs NN prior
    config = {"runs": 1, "steps": 2, "workers": 0, "seed": 0}
    paths = constrained.write(results, config, wall_s=1.0, out=tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert set(doc["summary"]["arms"]) == {a.label for a in constrained.ARMS}
    assert "violations: p = " in paths["md"].read_text()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
