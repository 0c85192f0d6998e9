"""The committed campaign results: each table.md is what report.py writes from its results.json.

The READMEs quote these tables, so a hand edit, or a change to the statistics or the table code that
was not followed by `heron bench --replot`, shows up here.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.campaign.report import campaign_table, load_campaign, resummarise
from benchmarks.campaign.scenarios import BO_SCENARIOS, get_scenario
from benchmarks.output import COMMITTED as RESULTS

# a BO campaign's folder is named after its scenario, its side campaigns lie in subfolders of it
CAMPAIGNS = sorted(
    p.parent for p in [*RESULTS.rglob("results.json"), *RESULTS.rglob("results.json.gz")]
    if p.parent.relative_to(RESULTS).parts[0] in BO_SCENARIOS
)


def test_every_campaign_folder_is_found():
    assert {p.relative_to(RESULTS).as_posix() for p in CAMPAIGNS} == {
        *BO_SCENARIOS, "fel73/no-starts", "fel73/recalibrated", "fel73/variants"
    }


@pytest.mark.parametrize("folder", CAMPAIGNS, ids=lambda p: p.relative_to(RESULTS).as_posix())
def test_the_table_is_the_runs_summarised(folder: Path):
    document = load_campaign(folder)
    scenario = get_scenario(document["scenario"])
    recomputed = resummarise(scenario, document)
    assert json.dumps(recomputed, allow_nan=True) == json.dumps(document["summary"], allow_nan=True)
    assert (folder / "table.md").read_text() == campaign_table(scenario, document)
