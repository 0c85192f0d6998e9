"""Where each graded injector prior puts the optimum: the truth at the prior's best settings.

A prior's r on random points says how it ranks the whole box; what a prior mean can give BO in its
first steps is its optimum. On the simulation study's 13-variable box (the truth is the shipped
``injector`` surrogate) this tabulates, for each graded variant and the ideal prior, r on uniform
settings and among the truth's best 10 % of them, and the truth's f at the prior's optimum as the
engine finds it (its first suggestion, with no data), beside the best of the 3 uniform random settings
every run starts from: both for the first ``--runs`` run seeds of the ``imperfect-priors`` campaign.

    python -m benchmarks.prior_optima [--samples 20000] [--runs 100] [--out DIR]

Writes DIR/prior-optima.md (default ./heron-results/prior-study).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from tqdm import tqdm

from benchmarks.output import default
from models.metrics import pearson

PRIORS = ("injector_poor", "injector_fair", "injector_good", "ideal")
CAMPAIGN = "imperfect-priors"  # whose run seeds give the engines' seeds and the random starts
BEST_SHARE = 0.10  # "the truth's best": the lowest tenth of f on the sample
BAND = torch.tensor([0.5, 0.05, 0.95], dtype=torch.float64)  # the median and the 5–95 % band


def _cells(f: torch.Tensor, box: torch.Tensor) -> str:
    """The median of `f` with its band, and the median's percentile among the box's sampled f (0: better
    than every sampled setting)."""
    median, low, high = f.quantile(BAND).tolist()
    return f"{median:.3f} [{low:.3f}–{high:.3f}] | {float((box < median).double().mean()) * 100:.0f}"


def _table(samples: int, runs: int) -> list[str]:
    from benchmarks.campaign.runner import _quiet_worker
    from benchmarks.campaign.scenarios import _injector_prior, _simulation_study, _uniform
    from benchmarks.campaign.spec import run_seed
    from service.engine import Engine

    _quiet_worker()
    torch.set_num_threads(1)
    world = _simulation_study()
    seeds = [run_seed(CAMPAIGN, run) for run in range(runs)]
    x = _uniform(world.bounds(), samples, seed=7)
    with torch.no_grad():
        truth = world.objective_prior(world.machine)
        y = truth(x)
        best_start = torch.stack([truth(world.initial_points(seed)).min() for seed in seeds])
    best = y <= y.quantile(BEST_SHARE)
    rows = [
        f"| prior | r on the box | r among the truth's best {BEST_SHARE:.0%} | truth at the prior's optimum (mm), "
        "median over runs [5–95 %] | its percentile of the box |",
        "|---|---|---|---|---|",
    ]
    for name in tqdm(PRIORS, desc="priors"):
        prior = world.objective_prior(_injector_prior(name))
        with torch.no_grad():
            p = prior(x)
        optima = []
        for seed in seeds:
            engine = Engine(world.problem, prior=prior, seed=seed)
            setting = engine.suggest()
            optima.append([setting[n] for n in world.variable_names])
        with torch.no_grad():
            f = truth(torch.tensor(optima, dtype=torch.float64))
        rows.append(f"| {name} | {pearson(p, y):.2f} | {pearson(p[best], y[best]):.2f} | {_cells(f, y)} |")
    rows.append(f"| (the best of 3 uniform random settings, the runs' start) | | | {_cells(best_start, y)} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Tabulate, print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20000, help="uniform settings of the box (default 20000)")
    parser.add_argument("--runs", type=int, default=100, help=f"{CAMPAIGN} runs whose seeds to use (default 100: all)")
    parser.add_argument("--out", type=Path, default=default("prior-study"))
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = _table(args.samples, args.runs)
    text = "\n".join([
        "# The graded priors' optima against the truth",
        "",
        f"13-variable box of the simulation study; {args.samples} uniform settings (seed 7); the prior's optimum "
        f"is the engine's first suggestion with no data (default settings), and the start the best of a run's 3 "
        f"random initial settings, for the run seeds of {CAMPAIGN} runs 0–{args.runs - 1}. f in mm (lower is better).",
        "",
        *rows,
        "",
        f"Runtime: {time.perf_counter() - started:.0f} s",
        "",
    ])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prior-optima.md").write_text(text)
    print(text)
    print(f"wrote {args.out / 'prior-optima.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
