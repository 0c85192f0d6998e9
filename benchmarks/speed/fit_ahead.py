"""Fitting the hyperparameters ahead, while the machine measures: suggest() time and best-seen, paired.

Every suggest() fitting on every evaluation (EngineSettings(lagged_fit_from=None)) against the
lagged fit at every n (lagged_fit_from=1: hyperparameters fitted on all but the latest evaluation;
fit_ahead() is called after each suggest(), untimed, as the daemon's engine worker calls it while
the machine measures), in the paired runs of benchmarks.speed.paired (9-D injector config, physics
simulator, shipped and constant priors). What it measured is why the default lags only from 100
evaluations on (see EngineSettings.lagged_fit_from); runs of 20 steps never get there.

    python -m benchmarks.speed.fit_ahead [--seeds 15] [--steps 20]
    python -m benchmarks.speed.fit_ahead --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "fit_ahead.json"


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings

    return (paired.Arm("inline", "fit in suggest(), on every evaluation", EngineSettings(lagged_fit_from=None)),
            paired.Arm("ahead", "fitted ahead, one evaluation behind", EngineSettings(lagged_fit_from=1),
                       fit_ahead=True))


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, lambda parser: None, _arms, "Fitting ahead")


if __name__ == "__main__":
    raise SystemExit(main())
