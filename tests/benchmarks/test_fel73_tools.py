"""The fel73 extended run (Fig. 5b) and the d = 73 suggest() timing, each cut to a few steps."""

from __future__ import annotations

import json

import pytest
import torch

from benchmarks import fel73_extended, fel73_speed
from benchmarks.output import COMMITTED as RESULTS
from service.engine import EngineSettings

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_extended_run_is_the_campaigns_run_continued_and_saved_with_its_figure(tmp_path, capsys):
    assert fel73_extended.main(["--minutes", "0", "--min-steps", "2", "--max-steps", "5", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "extended.json").read_text())
    assert doc["steps"] == 2 and len(doc["y"]) == 3 + 2 and len(doc["suggest_s"]) == 2  # 0 minutes: min-steps
    assert doc["best"] == [max(doc["y"][:i + 1]) for i in range(5)]
    committed = json.loads((RESULTS / "fel73" / "extended.json").read_text())
    # the same starts and noise; the tracking's last digits depend on the CPU's BLAS (Intel vs AMD: 2e-14 relative)
    assert doc["seed"] == committed["seed"] and doc["y"][:3] == pytest.approx(committed["y"][:3], rel=1e-9)
    assert (tmp_path / "extended.png").read_bytes()[:4] == b"\x89PNG"
    assert "2 steps in" in capsys.readouterr().out


def test_a_timed_step_at_d_73_splits_into_its_parts_and_the_table_shows_cpu_seconds():
    step = fel73_speed.time_step(5, None, 0, EngineSettings())
    assert set(step) == {"suggest_s", "suggest_cpu_s", "fit_s", "prior_search_s", "acquisition_s"}
    assert step["prior_search_s"] == 0.0 and 0 < step["fit_s"] + step["acquisition_s"] <= step["suggest_s"]
    row = {"prior": "constant", "n": 5, **{f"median_{k}": v for k, v in step.items()}, "max_suggest_s": 1.0}
    old = {k: v for k, v in row.items() if k != "median_suggest_cpu_s"}  # results from before the CPU column
    meta = {"repeats": 1, "large_repeats": 1, "load_average_1min_at_start": 1.0, "load_average_1min_at_end": 1.0}
    lines = fel73_speed.markdown([row, old], meta).splitlines()
    assert lines[-1].startswith("| constant | 5 |") and lines[-1].split(" | ")[3] == "-"
    assert lines[-2].split(" | ")[3] == f"{step['suggest_cpu_s']:.2f}"
