"""Fitting the hyperparameters ahead, while the machine measures: suggest() time and best-seen, paired.

The engine as it was (every suggest() fits on every evaluation, EngineSettings(lagged_fit=False))
against the lagged fit the daemon runs (hyperparameters fitted on all but the latest evaluation;
here fit_ahead() is called after each suggest(), untimed, as the daemon's engine worker calls it
while the machine measures), in the paired runs of benchmarks.speed.paired (9-D injector config,
physics simulator, shipped and constant priors).

    python -m benchmarks.speed.fit_ahead [--seeds 15] [--steps 20]
    python -m benchmarks.speed.fit_ahead --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "fit_ahead.json"


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings

    return (paired.Arm("inline", "fit in suggest(), on every evaluation", EngineSettings(lagged_fit=False)),
            paired.Arm("ahead", "fitted ahead, one evaluation behind", EngineSettings(), fit_ahead=True))


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, lambda parser: None, _arms, "Fitting ahead")


if __name__ == "__main__":
    raise SystemExit(main())
