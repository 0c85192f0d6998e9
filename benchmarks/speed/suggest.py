"""suggest() time vs the number of observations n, with the shipped run configs' own settings.

For d = 9 (service/share/configs/injector_9d.yaml: correlation-adaptive weight) and d = 13 (injector_13d:
linear flattening over 10 steps, so from n = 10 on the prior's weight is 0 and it is not used; the row
``13 / correlation`` keeps the 13-D problem's prior on with the 9-D config's weight policy, to show
what the prior costs there), each prior of benchmarks.speed.common, and n in --sizes.

Each timed call is a steady-state step of a run: the engine holds n − 2 evaluations (uniform in the
bounds, measured on the physics simulator) and has suggested once (the prior's optima are searched
there: that call is reported as ``first_s``); it observes the (n − 1)-th point and fits on n − 1
(Engine.fit_ahead, warm: what the daemon's engine worker does while the machine measures),
observes the n-th, and suggest() is timed, with the config's max-travel box around the last point.
Where the fit lags (from 100 evaluations on, and from 10 while the prior carries weight:
EngineSettings.lagged_fit_from) the call is the acquisition alone; elsewhere it refits on all n
(warm). ``fit_s`` is the latest fit. Median over
--repeats seeds; wall and CPU seconds; the load average before and after each row.

    python -m benchmarks.speed.suggest [--repeats 5] [--sizes 5 20 50 100 300]
    python -m benchmarks.speed.suggest --replot     # figure and table from the saved JSON
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks.speed import common

OUT = common.RESULTS / "suggest.json"
TARGET_S = 0.3


def step(cfg: Any, model: Any, truth: Any, n: int, seed: int) -> dict[str, float]:
    from service.daemon import wiring

    cfg = cfg.model_copy(update={"seed": seed})
    x = common.uniform_points(cfg, n, seed)
    with torch.no_grad():
        y = truth(x)
    evaluations = [(cfg.problem.as_dict(xi.tolist()), float(yi)) for xi, yi in zip(x, y)]
    engine = wiring.engine_of(cfg, model, evaluations[:-2])
    t0 = time.perf_counter()
    engine.suggest()  # the previous step: with a prior, its optima are searched here
    first = time.perf_counter() - t0
    engine.observe(*evaluations[-2])
    engine.fit_ahead()  # while the machine measures: a warm fit on n − 1
    engine.observe(*evaluations[-1])
    t0, c0 = time.perf_counter(), time.process_time()
    engine.suggest()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    state = engine.state
    return {"wall_s": wall, "cpu_s": cpu, "fit_s": state.fit_s, "acq_s": state.acq_s, "first_s": first,
            "w": state.prior_w}


def measure(dims: list[int], priors: list[str], sizes: list[int], repeats: int, workdir: Path) -> list[dict]:
    rows = []
    variants = [(d, None) for d in dims] + ([(13, "correlation")] if 13 in dims else [])
    for d, weight in variants:
        cfg = common.config(d)
        if weight is not None:
            weight_9d = common.config(9).prior.weight
            cfg = cfg.model_copy(update={"prior": cfg.prior.model_copy(update={"weight": weight_9d})})
        truth = common.truth(cfg)
        for prior in priors:
            if weight is not None and prior == "constant":
                continue
            model = common.prior_model(prior, workdir)
            for n in sizes:
                load_before = common.load()
                runs = [step(cfg, model, truth, n, seed) for seed in range(repeats)]
                row = {
                    "d": d, "prior": prior, "weight": "-" if prior == "constant" else weight or cfg.prior.weight.kind,
                    "n": n,
                    **{f"median_{k}": statistics.median(r[k] for r in runs) for k in runs[0]},
                    "max_wall_s": max(r["wall_s"] for r in runs),
                    "runs": runs, "load_before": load_before, "load_after": common.load(),
                }
                rows.append(row)
                print(f"d {d:2} {prior:8} {row['weight']:11} n {n:3}: suggest {row['median_wall_s']:.3f} s "
                      f"(cpu {row['median_cpu_s']:.3f}, fit {row['median_fit_s']:.3f}, acq {row['median_acq_s']:.3f}, "
                      f"first {row['median_first_s']:.2f}, w {row['median_w']:.2f}) load {load_before:.2f}",
                      flush=True)
    return rows


def table(results: dict) -> str:
    rows = results["rows"]
    sizes = sorted({r["n"] for r in rows})
    lines = [
        "| d | prior | weight | " + " | ".join(f"n = {n}" for n in sizes) + " | CPU at n = 50 | first call | load |",
        "|---|---|---|" + "---|" * len(sizes) + "---|---|---|",
    ]
    keys = list(dict.fromkeys((r["d"], r["prior"], r["weight"]) for r in rows))
    for d, prior, weight in keys:
        mine = {r["n"]: r for r in rows if (r["d"], r["prior"], r["weight"]) == (d, prior, weight)}
        cells = [f"{mine[n]['median_wall_s']:.3f} s" if n in mine else "" for n in sizes]
        cpu50 = f"{mine[50]['median_cpu_s']:.3f} s" if 50 in mine else ""
        first = statistics.median(r["median_first_s"] for r in mine.values())
        loads = [r[k] for r in mine.values() for k in ("load_before", "load_after")]
        cells += [cpu50, f"{first:.2f} s", f"{min(loads):.1f}–{max(loads):.1f}"]
        lines.append(f"| {d} | {prior} | {weight} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    rows = results["rows"]
    dims = sorted({r["d"] for r in rows})
    fig, axes = common.subplots(1, len(dims), figsize=(5.5 * len(dims), 4.2), sharey=True, squeeze=False)
    for ax, d in zip(axes[0], dims):
        for prior, weight in dict.fromkeys((r["prior"], r["weight"]) for r in rows if r["d"] == d):
            mine = sorted((r for r in rows if (r["d"], r["prior"], r["weight"]) == (d, prior, weight)),
                          key=lambda r: r["n"])
            label = f"{prior} ({weight} weight)" if prior != "constant" else prior
            ax.plot([r["n"] for r in mine], [r["median_wall_s"] for r in mine], marker="o", label=label)
        ax.axhline(TARGET_S, color="grey", linestyle="--", linewidth=1, label="target 0.3 s")
        ax.set(xscale="log", yscale="log", xlabel="observations n", title=f"d = {d}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("suggest() median wall time, s")
    common.save_figure(fig, path,
                       "suggest() with the shipped configs' settings (2-core box, shared; load in the table)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 20, 50, 100, 300])
    parser.add_argument("--dims", type=int, nargs="+", default=[9, 13], choices=[9, 13])
    parser.add_argument("--priors", nargs="+", default=list(common.PRIORS), choices=common.PRIORS)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true", help="only redraw the figure and table from --out")
    args = parser.parse_args(argv)
    from service.logs import configure_logging

    configure_logging(level="WARNING")  # the engine's per-step debug lines would bury the table
    torch.set_num_threads(1)
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        with tempfile.TemporaryDirectory() as workdir:
            started, machine = time.time(), common.machine()
            rows = measure(args.dims, args.priors, args.sizes, args.repeats, Path(workdir))
        results = {"meta": {**machine, "repeats": args.repeats, "wall_s": time.time() - started,
                            "note": "2-core box shared with other developers: see each row's load average"},
                   "rows": rows}
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
