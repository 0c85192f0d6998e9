"""`heron bench SCENARIO`: run one of the paper's benchmark campaigns and write its results.

    heron bench imperfect-priors --runs 10 --steps 30              # LocalCluster, 2 workers
    heron bench recovery --runs 100 --steps 30 --scheduler tcp://head:8786
    heron bench gp-scaling --runs 5                                 # repeats per n; --steps unused
    heron bench fel73 --runs 10 --steps 30                          # the 73-D study
    heron bench constrained --runs 30 --steps 20                    # constant vs NN-prior constraint models

Results go to benchmarks/results/<scenario>/: results.json, a PNG, table.md.
"""

from __future__ import annotations

import argparse

from benchmarks.output import WORKING

SCENARIO_NAMES = ("imperfect-priors", "prior-study", "gp-scaling", "recovery", "sim-to-machine",
                  "sim-to-machine-experiment", "amis-transfer", "constrained", "fel73", "fel73-nominal")
GP_SIZES = (50, 100, 200, 500, 1000, 2000, 3000, 4000)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sizes: comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--sizes: positive integers, got {text!r}")
    return sizes


HELP = "run a benchmark campaign of the paper's scenarios"
EXAMPLE = "heron bench recovery --runs 30 --workers 2"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", choices=SCENARIO_NAMES)
    parser.add_argument("--runs", type=_positive, default=None,
                        help="runs per prior (gp-scaling: timing repeats per n); default: the scenario's")
    parser.add_argument("--steps", type=_positive, default=None, help="BO steps after the initial points")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address; default: a LocalCluster here")
    parser.add_argument("--workers", type=_non_negative, default=2,
                        help="LocalCluster worker processes, 1 thread each (0: run in this process, no Dask)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; run i of every prior shares one seed")
    parser.add_argument("--arms", default=None, help="semicolon-separated subset of the scenario's arms")
    parser.add_argument("--sizes", type=_sizes, default=GP_SIZES, help="gp-scaling: training-set sizes n")
    parser.add_argument("--out", default=str(WORKING),
                        help="results folder (default ./heron-results; a checkout's committed results: "
                             "--out benchmarks/results)")
    parser.add_argument("--replot", action="store_true",
                        help="redraw the PNG and table from the scenario's results.json; run nothing")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import structlog

    log = structlog.get_logger(__name__)
    out = Path(args.out)
    started = time.perf_counter()
    if args.replot:
        return _replot(args.scenario, out)
    if args.scenario == "constrained":
        return _constrained(args, out, started)
    if args.scenario == "gp-scaling":
        from benchmarks.campaign.gp_scaling import run_gp_scaling
        from benchmarks.campaign.report import write_gp_scaling

        repeats = args.runs or 5
        result = run_gp_scaling(args.sizes, repeats, seed=args.seed)
        paths = write_gp_scaling(result, {"sizes": list(args.sizes), "repeats": repeats, "seed": args.seed},
                                 time.perf_counter() - started, out)
        log.info("gp-scaling written", **{k: str(v) for k, v in paths.items()})
        print(paths["md"].read_text())
        return 0

    from benchmarks.campaign.provenance import git_commit
    from benchmarks.campaign.report import write_campaign
    from benchmarks.campaign.runner import _world, run_campaign
    from benchmarks.campaign.scenarios import get_scenario

    commit = git_commit()  # now: the code the workers run, not whatever is checked out when they finish

    scenario = get_scenario(args.scenario)
    arms = [a.strip() for a in args.arms.split(";")] if args.arms else [a.label for a in scenario.arms]
    for label in arms:
        scenario.arm(label)  # unknown labels fail here, before any work is queued
    runs, steps = args.runs or scenario.default_runs, args.steps or scenario.default_steps
    results = run_campaign(scenario, runs, steps, arms, args.scheduler, args.workers, args.seed)
    wall_s = time.perf_counter() - started
    finished = len({r["run"] for r in results})
    config = {"runs": finished, "steps": steps, "arms": arms, "seed": args.seed, "workers": args.workers,
              "scheduler": args.scheduler or "LocalCluster", **({"runs_asked": runs} if finished < runs else {})}
    paths = write_campaign(scenario, _world(scenario.name), results, config, wall_s, out, commit)
    errors = [r for r in results if "error" in r]
    for r in errors[:3]:
        log.error("run failed", arm=r["arm"], run=r["run"], traceback=r["error"])
    log.info("campaign written", failed=len(errors), wall_s=round(wall_s, 1), **{k: str(v) for k, v in paths.items()})
    print(paths["md"].read_text())
    return 1 if errors else 0


def _constrained(args: argparse.Namespace, out, started: float) -> int:
    """Constant vs NN-prior constraint models on the injector (benchmarks/constrained.py)."""
    import time

    from benchmarks import constrained

    runs, steps = args.runs or 30, args.steps or 20
    results = constrained.run_campaign(runs, steps, args.workers, args.scheduler, args.seed)
    config = {"runs": runs, "steps": steps, "seed": args.seed, "workers": args.workers,
              "scheduler": args.scheduler or "LocalCluster"}
    paths = constrained.write(results, config, time.perf_counter() - started, out / "constrained" if out else None)
    print(paths["md"].read_text())
    return 1 if any("error" in r for r in results) else 0


def _replot(scenario_name: str, out) -> int:

    from benchmarks.campaign.report import load_campaign, render_campaign, save_campaign
    from benchmarks.output import WORKING

    folder = (out or WORKING) / scenario_name
    document = load_campaign(folder)
    if scenario_name == "constrained":
        from benchmarks.constrained import render

        print(render(document, folder)["md"].read_text())
        return 0
    if scenario_name == "gp-scaling":
        from benchmarks.campaign.plotting import plot_scaling

        plot_scaling(document, folder / "scaling.png")
        return 0
    from benchmarks.campaign.report import resummarise
    from benchmarks.campaign.scenarios import get_scenario

    scenario = get_scenario(scenario_name)
    document["summary"] = resummarise(scenario, document)
    save_campaign(document, folder)
    paths = render_campaign(scenario, document, folder)
    print(paths["md"].read_text())
    return 0
