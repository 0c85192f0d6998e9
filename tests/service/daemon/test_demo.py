"""The README's demo command, run end to end as an operator would run it (shortened to 2 steps)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.timeout(180)
def test_demo_tunes_the_injector_over_channel_access_and_writes_a_plot():
    # The demo chooses its own loopback ports and CA environment, like a fresh shell would.
    env = {k: v for k, v in os.environ.items() if not k.startswith("EPICS_")}
    done = subprocess.run(
        [sys.executable, "-m", "service.cli", "demo", "--steps", "2"],
        env=env, capture_output=True, text=True, timeout=170,
    )
    out = done.stdout
    assert done.returncode == 0, out[-2000:] + done.stderr[-2000:]
    assert "done after 2 steps" in out
    first, best = map(float, re.search(r"first point ([\d.]+), best ([\d.]+)", out).groups())
    assert best < first  # the first point is random over the 9-D box; tuning must beat it
    plot = Path(re.search(r"plot: (\S+\.png)", out).group(1))
    assert plot.stat().st_size > 10_000
