"""More starts for the acquisition's local searches: suggest() time and best-seen, paired.

The engine's budget (OptimizerSettings: 4 local searches from the best of 128 raw samples, plus the
prior's optima) against 16 from the best of 512 (Xopt's generators start more), in the paired runs of
benchmarks.speed.paired (9-D injector config, physics simulator). Measured with the constant prior,
whose acquisition evaluations are cheap: if more starts bought better runs anywhere, it would be there.

    python -m benchmarks.speed.restarts --priors constant --seeds 40 [--steps 20]
    python -m benchmarks.speed.restarts --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "restarts.json"


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings, OptimizerSettings

    wide = OptimizerSettings(num_restarts=16, raw_samples=512)
    return (paired.Arm("r4", "4 starts from 128 raw samples (the engine's)", EngineSettings()),
            paired.Arm("r16", "16 starts from 512 raw samples", EngineSettings(optimizer=wide)))


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, lambda parser: None, _arms, "Acquisition starts")


if __name__ == "__main__":
    raise SystemExit(main())
