"""The paper's Fig. 5b: one extended run of standard BO (constant prior) on the fel73 campaign's machine.

It is run ``--run`` of the fel73 campaign (the same seed, initial points and noise as that run of
every arm), continued for a wall-time budget: it stops after ``--minutes`` once it has made at least
``--min-steps`` steps, or at ``--max-steps``. Every step is appended to
``benchmarks/results/fel73/extended.json`` as it goes (a stopped run keeps what it did), and
``extended.png`` plots the best seen pulse energy against the step with the machine's optimum and,
from the campaign's ``results.json`` if it is there, each prior's median best after 1 and 5 steps.

    python -m benchmarks.fel73_extended --minutes 60 --min-steps 300
    python -m benchmarks.fel73_extended --replot
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from benchmarks.campaign.spec import run_seed
from benchmarks.output import default

OUT = default("fel73")
SCENARIO = "fel73"


def extended_run(run: int, minutes: float, min_steps: int, max_steps: int, path: Path) -> dict[str, Any]:
    """The constant-prior run, step by step, saved to ``path`` every 10 steps and at the end."""
    from benchmarks.campaign.loop import Measure
    from benchmarks.campaign.provenance import git_commit, machine_info, versions
    from benchmarks.campaign.runner import _quiet_worker, _world
    from benchmarks.campaign.scenarios import get_scenario
    from service.engine import Engine

    _quiet_worker()
    torch.set_num_threads(1)
    scenario, world = get_scenario(SCENARIO), _world(SCENARIO)
    seed = run_seed(SCENARIO, run)
    measure = Measure(world.machine, world.variable_names, world.constants, world.aliases, world.expression,
                      noise=scenario.noise, seed=seed)
    engine = Engine(world.problem, acquisition=dict(scenario.acquisition), seed=seed)
    names = world.variable_names
    doc: dict[str, Any] = {"scenario": SCENARIO, "arm": "constant prior", "run": run, "seed": seed,
                           "budget_minutes": minutes, "min_steps": min_steps, "max_steps": max_steps,
                           "load_average_1min_at_start": os.getloadavg()[0], "y": [], "suggest_s": [], "fit_s": [],
                           "acq_s": [], "fit_ok": [], "notes": world.notes, "git_commit": git_commit(),
                           "machine": machine_info(), "versions": versions()}
    for x0 in world.initial_points(seed):
        setpoints = dict(zip(names, x0.tolist()))
        doc["y"].append(measure(setpoints).objective)
        engine.observe(setpoints, doc["y"][-1])
    doc["n_initial"] = len(doc["y"])
    started = time.perf_counter()
    bar = tqdm(total=max_steps, desc="extended constant-prior run", unit="step")
    for step in range(1, max_steps + 1):
        t0 = time.perf_counter()
        setpoints = engine.suggest()
        doc["suggest_s"].append(time.perf_counter() - t0)
        engine.fit_ahead()  # what the daemon's engine worker does while the machine measures
        doc["y"].append(measure(setpoints).objective)
        engine.observe(setpoints, doc["y"][-1])
        state = engine.state
        doc["fit_s"].append(state.fit_s)
        doc["acq_s"].append(state.acq_s)
        doc["fit_ok"].append(state.fit_ok)
        doc["steps"], doc["wall_s"] = step, time.perf_counter() - started
        bar.update()
        bar.set_postfix(best=f"{max(doc['y']):.3g} mJ", suggest=f"{doc['suggest_s'][-1]:.1f} s")
        if step % 10 == 0:
            _save(doc, path)
        if doc["wall_s"] > 60 * minutes and step >= min_steps:
            break
    bar.close()
    doc["load_average_1min_at_end"] = os.getloadavg()[0]
    _save(doc, path)
    return doc


def _save(doc: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    doc["best"] = np.maximum.accumulate(doc["y"]).tolist()
    path.write_text(json.dumps(doc, indent=1))


def campaign_references(folder: Path) -> dict[str, dict[str, float]]:
    """Each prior's median best after 1 and 5 steps, from the campaign's results (empty if absent)."""
    from benchmarks.campaign.report import load_campaign

    if not any((folder / name).exists() for name in ("results.json", "results.json.gz")):
        return {}
    summary = load_campaign(folder)["summary"]
    return {row["arm"]: {s: row["median_best"][s] for s in ("1", "5") if s in row["median_best"]} for row in summary}


def plot(doc: dict[str, Any], references: dict[str, dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = doc["best"][doc["n_initial"] - 1:]  # step 0: the best of the initial points
    steps = np.arange(len(best))
    fig, ax = plt.subplots(figsize=(7.2, 4.4), dpi=130)
    ax.scatter(steps[1:], doc["y"][doc["n_initial"]:], s=4, color="0.7", label="measured at each step")
    ax.plot(steps, best, color="tab:blue", lw=1.8, ls="--", label="constant prior: best seen")
    optimum = doc["notes"]["design_on_nominal_mJ"]
    ax.axhline(optimum, color="k", lw=1, label=f"the machine's optimum ({optimum:.2f} mJ, its own design)")
    colours = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"][1:])
    for arm in ("NN prior", "Cheetah prior (nominal)", "Cheetah prior, recalibrated every 5 steps"):
        if arm in references and "1" in references[arm]:
            colour = next(colours)
            ax.axhline(references[arm]["1"], color=colour, lw=1, ls=":",
                       label=f"{arm}: campaign median after 1 step ({references[arm]['1']:.2f} mJ)")
    ax.set(xlabel="step", ylabel="FEL pulse energy (mJ)", ylim=(0, optimum * 1.08),
           title=f"fel73: an extended run of standard BO ({doc['steps']} steps, {doc['wall_s'] / 60:.0f} min)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, frameon=False, loc="center right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="wall-time budget (default 60)")
    parser.add_argument("--min-steps", type=int, default=300, help="steps to make whatever the budget (default 300)")
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--run", type=int, default=0, help="which campaign run's seed to continue (default 0)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true", help="redraw extended.png from extended.json")
    args = parser.parse_args(argv)
    path = args.out / "extended.json"
    if args.replot:
        doc = json.loads(path.read_text())
    else:
        doc = extended_run(args.run, args.minutes, args.min_steps, args.max_steps, path)
    plot(doc, campaign_references(args.out), args.out / "extended.png")
    print(f"{doc['steps']} steps in {doc['wall_s'] / 60:.1f} min; best {doc['best'][-1]:.3f} mJ; "
          f"wrote {path} and {args.out / 'extended.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
