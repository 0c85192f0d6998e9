"""Heron and Xopt side by side on the 9-D injector problem, one step of each in turn.

The problem is service/share/configs/injector_9d.yaml (9 variables, its bounds and max-travel box, the
objective sqrt(sx² + sy²) + |sx − sy| of the OTR2 sizes in µm, minimized). The machine is the shipped
injector surrogate, noise-free, so with the ``perfect`` prior both tools' prior mean is the objective
itself; with ``constant`` neither has a prior. Per seed (0-4) both start from the same three random
initial points (the config's initial block with that seed) and take 20 steps; a Heron step and an
Xopt step alternate, the order swapped every step, so both see the same load on the shared box.

Each tool runs as its users would set it up:

- Heron: service.daemon.wiring.engine_of(config, prior model): LogEI, the config's correlation-adaptive
  prior weight, the max-travel box around the last point; suggest() is timed.
- Xopt 3.2.2: ExpectedImprovementGenerator (analytic LogEI for one candidate, its default
  numerical optimizer), the prior as StandardModelConstructor(mean_modules={"f": ...}), the same
  max-travel box as max_travel_distances (fractions of each range); generate(1) is timed.

Xopt is not a dependency of Heron: run this in a venv of its own, with Heron and the ``bench-xopt``
extra installed against the project's constraints (else pip takes a CUDA build of torch for Xopt):

    python3 -m venv /tmp/xopt && /tmp/xopt/bin/pip install -c constraints.txt torch
    /tmp/xopt/bin/pip install -c constraints.txt -e '.[bench,bench-xopt]'

    python -m benchmarks.speed.xopt [--seeds 0 1 2 3 4] [--steps 20]   # Heron against Xopt, run i against run i
    python -m benchmarks.speed.xopt --replot
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from benchmarks.campaign.stats import compare
from benchmarks.speed import common

OUT = common.RESULTS / "xopt.json"
PRIORS = ("perfect", "constant")


def _xopt_generator(cfg: Any, prior: nn.Module | None) -> Any:
    from xopt import VOCS
    from xopt.generators.bayesian import ExpectedImprovementGenerator
    from xopt.generators.bayesian.models.standard import StandardModelConstructor

    vocs = VOCS(variables={v.name: [v.low, v.high] for v in cfg.variables}, objectives={"f": "MINIMIZE"})
    gp = StandardModelConstructor()
    if prior is not None:
        assert vocs.variable_names == [v.name for v in cfg.variables]  # the prior's input order
        # Xopt's mean modules map [..., n, d] to [..., n] (its own tests' convention), as ObjectivePrior does
        gp = StandardModelConstructor(mean_modules={"f": prior})
    travel = [v.max_travel / (v.high - v.low) for v in cfg.variables]
    return ExpectedImprovementGenerator(vocs=vocs, gp_constructor=gp, max_travel_distances=travel)


def run(cfg: Any, kind: str, seed: int, steps: int) -> dict[str, Any]:
    import pandas as pd

    from models.io import load_shipped
    from service.daemon import wiring

    model = load_shipped("injector")
    f = common.measure(cfg, wiring.objective_prior(cfg, model))
    names = [v.name for v in cfg.variables]
    cfg, initial = common.seeded(cfg, seed)
    heron = wiring.engine_of(cfg, model if kind == "perfect" else None)
    xopt = _xopt_generator(cfg, wiring.objective_prior(cfg, model) if kind == "perfect" else None)
    ys: dict[str, list[float]] = {"heron": [], "xopt": []}
    for x in initial:
        y = f(x)
        heron.observe(x, y)
        ys["heron"].append(y)
        ys["xopt"].append(y)
    xopt.add_data(pd.DataFrame([{**x, "f": ys["xopt"][i]} for i, x in enumerate(initial)]))
    times: dict[str, list[float]] = {"heron": [], "xopt": []}
    loads = []
    for k in range(steps):
        for tool in (("heron", "xopt") if k % 2 == 0 else ("xopt", "heron")):
            t0 = time.perf_counter()
            if tool == "heron":
                x = heron.suggest()
            else:
                x = {n: float(v) for n, v in xopt.generate(1)[0].items() if n in names}
            times[tool].append(time.perf_counter() - t0)
            if tool == "heron":
                heron.fit_ahead()  # untimed: the daemon's engine worker fits while the machine measures
            y = f(x)
            ys[tool].append(y)
            if tool == "heron":
                heron.observe(x, y)
            else:
                xopt.add_data(pd.DataFrame([{**x, "f": y}]))
        loads.append(common.load())
        print(f"  {kind} seed {seed} step {k + 1}: heron {times['heron'][-1]:.2f} s best {min(ys['heron']):.1f}, "
              f"xopt {times['xopt'][-1]:.2f} s best {min(ys['xopt']):.1f} (load {loads[-1]:.1f})", flush=True)
    n0 = len(initial)
    best = {tool: [min(v[: n0 + k]) for k in range(steps + 1)] for tool, v in ys.items()}  # step 0: initial
    return {"prior": kind, "seed": seed, "y": ys, "best": best, "step_s": times, "load": loads}


def summary(results: dict) -> dict[str, Any]:
    out = {}
    for kind in {r["prior"] for r in results["runs"]}:
        runs = [r for r in results["runs"] if r["prior"] == kind]
        med = {t: statistics.median(s for r in runs for s in r["step_s"][t]) for t in ("heron", "xopt")}
        steps = len(runs[0]["best"]["heron"])
        best = {t: [statistics.median(r["best"][t][k] for r in runs) for k in range(steps)] for t in ("heron", "xopt")}
        out[kind] = {
            "median_step_s": med,
            "ratio_xopt_over_heron": med["xopt"] / med["heron"],
            "median_best": best,
            "heron_no_worse_every_step": all(h <= x for h, x in zip(best["heron"], best["xopt"])),
            # seed i of Heron against seed i of Xopt: the same initial points
            "at": {k: compare([r["best"]["heron"][k] for r in runs], [r["best"]["xopt"][k] for r in runs],
                              maximize=False) for k in (5, 10, 20) if k < steps},
            "load": [min(v for r in runs for v in r["load"]), max(v for r in runs for v in r["load"])],
        }
    return out


def table(results: dict) -> str:
    s = results["summary"]
    lines = ["| prior | runs | Heron step (median) | Xopt step (median) | Xopt / Heron | median best after 5 / 10 / 20 "
             "steps, Heron | same, Xopt | Heron ≤ Xopt every step (median) | Heron against Xopt, paired Wilcoxon p "
             "(runs Heron better) at 5 / 10 / 20 | load |", "|---|---|---|---|---|---|---|---|---|---|"]
    for kind in PRIORS:
        if kind not in s:
            continue
        r = s[kind]
        b = r["median_best"]
        pick = [k for k in (5, 10, 20) if k < len(b["heron"])]
        tests = " / ".join("tied" if a["p_wilcoxon"] is None else f"{a['p_wilcoxon']:.2g} ({a['better']})"
                           for a in r.get("at", {}).values()) or "–"
        runs = sum(1 for run in results["runs"] if run["prior"] == kind)
        lines.append(
            f"| {kind} | {runs} | {r['median_step_s']['heron']:.2f} s | {r['median_step_s']['xopt']:.2f} s | "
            f"{r['ratio_xopt_over_heron']:.1f} | " + " / ".join(f"{b['heron'][k]:.0f}" for k in pick) + " µm | "
            + " / ".join(f"{b['xopt'][k]:.0f}" for k in pick) + " µm | "
            + f"{'yes' if r['heron_no_worse_every_step'] else 'no'} | {tests} | {r['load'][0]:.1f}–{r['load'][1]:.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    s = results["summary"]
    kinds = [k for k in PRIORS if k in s]
    fig, axes = common.subplots(2, len(kinds), figsize=(5.5 * len(kinds), 7), squeeze=False)
    for j, kind in enumerate(kinds):
        runs = [r for r in results["runs"] if r["prior"] == kind]
        ax = axes[0][j]
        for tool, color in (("heron", "C0"), ("xopt", "C1")):
            for r in runs:
                ax.plot(r["best"][tool], color=color, alpha=0.25, linewidth=0.8)
            ax.plot(s[kind]["median_best"][tool], color=color, linewidth=2, label=f"{tool} (median of {len(runs)})")
        ax.set(yscale="log", xlabel="step", ylabel="best seen, µm", title=f"{kind} prior: best seen")
        ax.legend(fontsize=8)
        ax = axes[1][j]
        for tool, color in (("heron", "C0"), ("xopt", "C1")):
            steps = list(zip(*[r["step_s"][tool] for r in runs]))
            medians = [statistics.median(t) for t in steps]
            ax.plot(range(1, len(steps) + 1), medians, color=color, marker=".", label=tool)
        ax.set(yscale="log", xlabel="step", ylabel="step time (median over seeds), s",
               title=f"{kind} prior: Xopt / Heron = {s[kind]['ratio_xopt_over_heron']:.1f}")
        ax.legend(fontsize=8)
    common.save_figure(fig, path, "Heron vs Xopt 3.2.2, injector_9d, steps alternated (2-core shared box)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--priors", nargs="+", default=list(PRIORS), choices=PRIORS)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true")
    args = parser.parse_args(argv)
    from service.logs import configure_logging

    configure_logging(level="WARNING")
    torch.set_num_threads(1)
    if args.replot:
        results = json.loads(args.out.read_text())
        results["summary"] = summary(results)  # derived from the runs: older files get today's statistics
    else:
        import xopt

        cfg = common.config(9)
        started, machine = time.time(), common.machine()
        runs = [run(cfg, kind, seed, args.steps) for kind in args.priors for seed in args.seeds]
        meta = {**machine, "xopt": xopt.__version__, "wall_s": time.time() - started}
        results = {"meta": meta, "runs": runs}
        results["summary"] = summary(results)
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
