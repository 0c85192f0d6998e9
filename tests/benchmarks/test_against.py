"""benchmarks.campaign.against: a re-run's runs paired with the earlier runs of the same seeds."""

from benchmarks.campaign.against import against


def _doc(arms: dict[str, list[list[float | None]]], key: str = "best") -> dict:
    runs = [{"arm": arm, "run": i, key: curve} for arm, curves in arms.items() for i, curve in enumerate(curves)]
    return {"runs": runs}


def test_changed_runs_are_counted_against_their_twins_at_the_last_step():
    old = _doc({"constant": [[3.0, 2.0], [4.0, 1.0]], "prior": [[3.0, 1.0], [4.0, 2.0], [5.0, 3.0]]})
    new = _doc({"constant": [[3.0, 2.0], [4.0, 1.0]], "prior": [[3.0, 0.5], [4.0, 2.5], [5.0, 3.0]]})
    rows = {r["arm"]: r for r in against(new, old)}
    assert rows["constant"]["tied"] == rows["constant"]["n"] == 2  # unchanged: every run repeats
    prior = rows["prior"]
    assert (prior["better"], prior["worse"], prior["tied"], prior["step"]) == (1, 1, 1, 1)


def test_a_rising_best_counts_higher_as_better_and_runs_without_a_feasible_point_are_left_out():
    old = _doc({"prior": [[None, 0.2, 0.5], [0.1, 0.3, 0.4], [None, None, None]]}, key="best_feasible")
    new = _doc({"prior": [[None, 0.3, 0.6], [0.1, 0.2, 0.45], [None, None, 0.1]]}, key="best_feasible")
    (row,) = against(new, old)
    assert (row["n"], row["better"], row["worse"]) == (2, 2, 0)
