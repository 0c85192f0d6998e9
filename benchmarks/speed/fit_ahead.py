"""Fitting the hyperparameters ahead, while the machine measures: suggest() time and best-seen, paired.

Every suggest() fitting on every evaluation (EngineSettings with lagged_fit_from and
lagged_fit_with_prior_from None) against the lagged fit from --ahead-from evaluations on (1: at every
n; hyperparameters fitted on all but the latest evaluation; fit_ahead() is called after each
suggest(), untimed, as the daemon's engine worker calls it while the machine measures), in the paired
runs of benchmarks.speed.paired (9-D injector config, physics simulator, shipped and constant
priors). What it measured is why the default lags from 100 evaluations on, and from 10 while a prior
carries weight (see EngineSettings.lagged_fit_from).

    python -m benchmarks.speed.fit_ahead [--seeds 15] [--steps 20] [--ahead-from 1]
    python -m benchmarks.speed.fit_ahead --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "fit_ahead.json"


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings

    k = args.ahead_from
    inline = EngineSettings(lagged_fit_from=None, lagged_fit_with_prior_from=None)
    ahead = EngineSettings(lagged_fit_from=k, lagged_fit_with_prior_from=k)
    legend = "fitted ahead, one evaluation behind" + (f", from n = {k}" if k > 1 else "")
    return (paired.Arm("inline", "fit in suggest(), on every evaluation", inline),
            paired.Arm("ahead", legend, ahead, fit_ahead=True))


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ahead-from", type=int, default=1, help="the lagged arm lags from this many evaluations on")


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, _options, _arms, "Fitting ahead")


if __name__ == "__main__":
    raise SystemExit(main())
