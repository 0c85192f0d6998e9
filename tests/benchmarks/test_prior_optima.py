"""The graded priors' optima against the truth, on a small sample."""

from __future__ import annotations

import pytest

from benchmarks import prior_optima

pytestmark = pytest.mark.timeout(120)


def test_the_ideal_priors_optimum_beats_every_sampled_setting_and_each_prior_has_a_row(tmp_path, capsys):
    assert prior_optima.main(["--samples", "400", "--runs", "1", "--out", str(tmp_path)]) == 0
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:]
            for line in (tmp_path / "prior-optima.md").read_text().splitlines() if line.startswith("| ")}
    assert set(prior_optima.PRIORS) < set(rows)
    r, r_best, _, percentile = rows["ideal"]
    assert (r, r_best, percentile) == ("1.00", "1.00", "0 |")  # the truth as prior: its optimum is the truth's
    assert float(rows["injector_good"][0]) > float(rows["injector_fair"][0]) > float(rows["injector_poor"][0])
    assert "wrote" in capsys.readouterr().out
