"""What the acquisition optimizer's line searches cost and buy: suggest() time and best-seen, paired.

L-BFGS-B tries up to `maxls` points per line search, and a line search that finds no acceptable
point ends its local search. On the shipped float32 prior's surface, kinked where |sx − sy| is (see
OptimizerSettings), scipy's 20 bounce; the arms are 20 against --maxls (default 8, the engine's since
this study). In the paired runs of benchmarks.speed.paired (9-D injector config, physics simulator).

    python -m benchmarks.speed.line_search --priors shipped --seeds 80 --workers 2 [--maxls 8]
    python -m benchmarks.speed.line_search --priors foreign --seeds 40 --workers 2 --out OUT.json
    python -m benchmarks.speed.line_search --replot
"""

from __future__ import annotations

import argparse

from benchmarks.speed import common, paired

OUT = common.RESULTS / "line_search.json"


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--maxls", type=int, default=8, help="the shorter line search (default 8)")


def _arms(args: argparse.Namespace) -> tuple[paired.Arm, paired.Arm]:
    from service.engine import EngineSettings, OptimizerSettings

    long, short = (EngineSettings(optimizer=OptimizerSettings(maxls=n)) for n in (20, args.maxls))
    return (paired.Arm("maxls20", "line searches of up to 20 points (scipy's)", long),
            paired.Arm("short", f"up to {args.maxls} points", short))


def main(argv: list[str] | None = None) -> int:
    return paired.main(argv, __doc__, OUT, _arguments, _arms, "Line-search length")


if __name__ == "__main__":
    raise SystemExit(main())
