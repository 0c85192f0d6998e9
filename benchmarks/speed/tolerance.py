"""What the acquisition optimizer's tolerance costs and buys: suggest() time and best-seen, paired.

L-BFGS-B's ftol at scipy's default (2.2e-9, the engine's; see OptimizerSettings for why) against
--ftol (default 1e-6), in the paired runs of benchmarks.speed.paired (9-D injector config, physics
simulator, shipped and constant priors). Measured before the lagged fit (EngineSettings.lagged_fit_from): its JSON is
kept as measured, so the arms here fit inline at every step, as the engine then did.

    python -m benchmarks.speed.tolerance [--seeds 15] [--steps 20]
    python -m benchmarks.speed.tolerance --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "tolerance.json"
SCIPY_FTOL = 2.2204460492503131e-09


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ftol", type=float, default=1e-6, help="the loose tolerance (default 1e-6)")


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings, OptimizerSettings

    def settings(ftol: float) -> EngineSettings:
        # both tolerances: with the shipped (float32) prior the engine would otherwise use float32_prior_ftol
        return EngineSettings(optimizer=OptimizerSettings(ftol=ftol, float32_prior_ftol=ftol), lagged_fit_from=None)

    return (paired.Arm("scipy", "scipy's ftol 2.2e-9", settings(SCIPY_FTOL)),
            paired.Arm("loose", f"ftol {args.ftol:g}", settings(args.ftol)))


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, _arguments, _arms, "Acquisition tolerance")


if __name__ == "__main__":
    raise SystemExit(main())
