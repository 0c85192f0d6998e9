"""suggest() wall time at d = 73 (fel73) against n: constant, NN and Cheetah priors, and where it goes.

Each timed call is a steady-state step, as in benchmarks/speed/suggest.py: the engine holds n − 2
evaluations and has suggested once, observes the (n − 1)-th and fits on n − 1 (warm), then observes
the n-th point and suggest() is timed. Its parts: the search for the prior's own optima (the engine's
``prior_optima``, timed by wrapping it) and the acquisition search (``acq_s`` less the prior's
search). The GP fit (``EngineState.fit_s``): the latest, inside the timed call below 100
evaluations, outside it (the fit on n − 1, ahead) from 100 on (EngineSettings.lagged_fit_from).
The engine is used as it is (default ``EngineSettings``).

The n points are drawn as BO sees them in a run: half uniform in the box, half between the design
and a uniform point (``models.fel73.training.settings_mixture``); their objective is the nominal
simulator's pulse energy. Priors: the shipped NN ``fel73`` and the nominal simulator itself; and
``nn-lean``, the NN prior with smaller optimizer budgets (``LEAN``: what EngineSettings allows today
without touching the engine, to show what the budgets cost; not the service's default).

    python -m benchmarks.fel73_speed [--sizes 5,20,50,100,200,400,900] [--repeats 3] [--priors constant,nn,cheetah]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import torch
from tqdm import tqdm

from benchmarks.output import default
from service.engine import Engine, EngineSettings, ObjectivePrior
from service.engine.acquisition import OptimizerSettings
from service.logs import configure_logging

RESULTS = default("fel73")
SIZES = (5, 20, 50, 100, 200, 400, 900)
PRIORS = ("constant", "nn", "nn-lean", "cheetah")
LEAN = EngineSettings(optimizer=OptimizerSettings(maxiter=30, prior_raw_samples=128, prior_restarts=2))
LARGE_N = 400
TARGET_N, TARGET_S = 100, 1.0  # the target: median suggest() at n = 100 with the NN prior, on the 2-core box


def _problem():
    from models.fel73 import FEL73_INPUTS
    from service.problem import Objective, Problem, Variable

    variables = [Variable(name=c.name, unit=c.unit, low=c.low, high=c.high) for c in FEL73_INPUTS]
    return Problem(variables=variables, objective=Objective(name="pulse_energy", direction="maximize"))


def _prior(kind: str) -> ObjectivePrior | None:
    from models.fel73 import FEL73_INPUTS, PULSE_ENERGY

    if kind == "constant":
        return None
    if kind in ("nn", "nn-lean"):
        from models.io import load_shipped

        model = load_shipped("fel73")
    else:
        model = _simulator()
    return ObjectivePrior(model, [c.name for c in FEL73_INPUTS], {}, {"E": PULSE_ENERGY}, "E")


@functools.cache
def _simulator():
    """The nominal tracking: the data's objective, and the Cheetah prior."""
    from models.fel73 import Fel73Simulator

    return Fel73Simulator()


@contextlib.contextmanager
def _timed_prior_search(seconds: list[float]) -> Iterator[None]:
    """Time every call of the engine's prior_optima into ``seconds``."""
    from service.engine import engine

    original = engine.prior_optima

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            seconds.append(time.perf_counter() - t0)

    engine.prior_optima = timed
    try:
        yield
    finally:
        engine.prior_optima = original


def time_step(n: int, prior: ObjectivePrior | None, seed: int, settings: EngineSettings) -> dict[str, float]:
    """Seconds of one steady-state suggest() at n observations, and of its parts."""
    from models.fel73.training import settings_mixture

    problem = _problem()
    x = settings_mixture(n, seed)
    with torch.no_grad():
        y = _simulator()(x)[:, 0]
    evaluations = [(problem.as_dict(xi.tolist()), float(yi)) for xi, yi in zip(x, y)]
    engine = Engine.from_evaluations(problem, evaluations[:-2], prior=prior, acquisition={"kind": "ei"}, seed=seed,
                                     settings=settings)
    engine.suggest()  # the previous step
    engine.observe(*evaluations[-2])
    engine.fit_ahead()  # while the machine measures: a warm fit on n − 1
    engine.observe(*evaluations[-1])
    searches: list[float] = []
    with _timed_prior_search(searches):
        t0, cpu0 = time.perf_counter(), time.process_time()
        engine.suggest()
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    state = engine.state
    prior_s = sum(searches)
    # CPU seconds as well: on the shared box the wall time is mostly waiting for a core under load
    return {"suggest_s": wall, "suggest_cpu_s": cpu, "fit_s": state.fit_s, "prior_search_s": prior_s,
            "acquisition_s": state.acq_s - prior_s}


def measure(sizes: tuple[int, ...], priors: tuple[str, ...], repeats: int, large_repeats: int,
            cheetah_max_n: int) -> list[dict]:
    """Every (prior, n); ``large_repeats`` steps from n = LARGE_N on (a fit there takes many seconds)."""
    rows = []
    grid = [(p, n) for p in priors for n in sizes if not (p == "cheetah" and n > cheetah_max_n)]
    for kind, n in tqdm(grid, desc="fel73 suggest()", unit="size"):
        prior = _prior(kind)
        settings = LEAN if kind == "nn-lean" else EngineSettings()
        count = repeats if n < LARGE_N else large_repeats
        steps = [time_step(n, prior, seed, settings) for seed in range(count)]
        row: dict = {"prior": kind, "n": n, "repeats": count}
        for key in steps[0]:
            row[f"median_{key}"] = statistics.median(s[key] for s in steps)
        row["max_suggest_s"] = max(s["suggest_s"] for s in steps)
        row["all"] = steps
        rows.append(row)
        tqdm.write(f"{kind:>8} n={n:>4}: suggest {row['median_suggest_s']:.2f} s (fit {row['median_fit_s']:.2f}, "
                   f"prior search {row['median_prior_search_s']:.2f}, acquisition {row['median_acquisition_s']:.2f})")
    return rows


def markdown(rows: list[dict], meta: dict) -> str:
    lines = [
        "# suggest() at d = 73 (fel73)",
        "",
        f"Median of {meta['repeats']} steady-state steps per n ({meta['large_repeats']} from n = {LARGE_N} on; warm "
        "hyperparameters), EI, default EngineSettings (1 torch thread; `nn-lean`: maxiter 30, prior_raw_samples 128, "
        "prior_restarts 2), on the shared 2-core box (load average "
        f"{meta['load_average_1min_at_start']:.1f} at the start, {meta['load_average_1min_at_end']:.1f} at the end).",
        "",
        "| prior | n | suggest (s) | suggest CPU (s) | GP fit (s) | prior's optima (s) | acquisition (s) "
        "| max suggest (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cpu = f"{r['median_suggest_cpu_s']:.2f}" if "median_suggest_cpu_s" in r else "-"  # not in older results
        lines.append(f"| {r['prior']} | {r['n']} | {r['median_suggest_s']:.2f} | {cpu} | {r['median_fit_s']:.2f} | "
                     f"{r['median_prior_search_s']:.2f} | {r['median_acquisition_s']:.2f} | {r['max_suggest_s']:.2f} |")
    target = next((r for r in rows if r["prior"] == "nn" and r["n"] == TARGET_N), None)
    if target is not None:
        met = "met" if target["median_suggest_s"] <= TARGET_S else "NOT met"
        lines += ["", f"Target: NN prior at n = {TARGET_N}, median ≤ {TARGET_S} s: "
                  f"{target['median_suggest_s']:.2f} s, {met}."]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=120)
    for kind in dict.fromkeys(r["prior"] for r in rows):
        mine = [r for r in rows if r["prior"] == kind]
        axes[0].plot([r["n"] for r in mine], [r["median_suggest_s"] for r in mine], "o-", label=kind)
    axes[0].axhline(TARGET_S, color="0.5", ls=":", lw=1, label=f"target at n = {TARGET_N}")
    axes[0].set(xscale="log", yscale="log", xlabel="observations n", ylabel="suggest() median (s)",
                title="suggest() at d = 73")
    nn = [r for r in rows if r["prior"] == "nn"]
    if nn:
        n = [r["n"] for r in nn]
        parts = {"GP fit": "median_fit_s", "prior's optima": "median_prior_search_s",
                 "acquisition": "median_acquisition_s"}
        axes[1].stackplot(range(len(n)), *[[r[k] for r in nn] for k in parts.values()], labels=list(parts))
        axes[1].set_xticks(range(len(n)), [str(v) for v in n])
        axes[1].set(xlabel="observations n", ylabel="seconds (median)", title="NN prior: where the time goes")
        axes[1].legend(loc="upper left", fontsize=8, frameon=False)
    axes[0].legend(fontsize=8, frameon=False)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _sizes(text: str) -> tuple[int, ...]:
    return tuple(int(s) for s in text.split(","))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=_sizes, default=SIZES, help="observation counts n, comma-separated")
    parser.add_argument("--priors", default=",".join(PRIORS), help=f"comma-separated subset of {PRIORS}")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--large-repeats", type=int, default=1, help=f"repeats from n = {LARGE_N} on")
    parser.add_argument("--cheetah-max-n", type=int, default=200, help="largest n timed with the Cheetah prior")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    priors = tuple(args.priors.split(","))
    unknown = sorted(set(priors) - set(PRIORS))
    if unknown:
        parser.error(f"--priors: unknown {unknown}; choose from {PRIORS}")
    configure_logging(level="WARNING")  # the engine's per-step debug lines would bury the table
    torch.set_num_threads(1)
    load_at_start = os.getloadavg()[0]
    started = time.perf_counter()
    rows = measure(args.sizes, priors, args.repeats, args.large_repeats, args.cheetah_max_n)
    meta = {"repeats": args.repeats, "large_repeats": args.large_repeats, "lean": LEAN.model_dump(),
            "torch": torch.__version__, "cpus": os.cpu_count(),
            "load_average_1min_at_start": load_at_start, "load_average_1min_at_end": os.getloadavg()[0],
            "wall_s": time.perf_counter() - started,
            "note": "2-core CPU box shared with other jobs: a load average above 2 means waiting for a core"}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    (args.out / "speed.md").write_text(markdown(rows, meta))
    plot(rows, args.out / "speed.png")
    print(markdown(rows, meta))
    print(f"saved {args.out / 'speed.json'}, speed.md, speed.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
