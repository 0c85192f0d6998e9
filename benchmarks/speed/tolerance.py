"""What the acquisition optimizer's tolerance costs and buys: suggest() time and best-seen, paired.

The 9-D injector run config (service/share/configs/injector_9d.yaml: its bounds, max-travel box and
correlation-adaptive weight), measured on the injector's physics simulator through the config's
objective (so the shipped prior is good, not perfect). Per seed, a run with L-BFGS-B's ftol at
scipy's default (2.2e-9, the engine's; see OptimizerSettings for why) and one at --ftol (default
1e-6) start from the same three initial points and take --steps steps each, one step of each in
turn so both see the same load; with the shipped prior and with the constant prior. Reported:
median suggest() time, evaluations of the acquisition per step, and the median best-seen at steps 5,
10 and 20 with the paired Wilcoxon p-value (run i against run i) of the loose tolerance against scipy's.

    python -m benchmarks.speed.tolerance [--seeds 15] [--steps 20]
    python -m benchmarks.speed.tolerance --replot
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks.campaign.stats import compare
from benchmarks.speed import common

OUT = common.RESULTS / "tolerance.json"
SCIPY_FTOL = 2.2204460492503131e-09
PRIORS = ("shipped", "constant")


def run(cfg: Any, prior: str, seed: int, steps: int, ftol: float) -> dict[str, Any]:
    from service.daemon import wiring
    from service.engine import EngineSettings, OptimizerSettings, acquisition

    f = common.measure(cfg, common.truth(cfg))
    model = common.prior_model(prior, Path("."))
    cfg, initial = common.seeded(cfg, seed)
    engines = {}
    for label, tolerance in (("scipy", SCIPY_FTOL), ("loose", ftol)):
        engine = wiring.engine_of(cfg, model)
        engine.settings = EngineSettings(optimizer=OptimizerSettings(ftol=tolerance))
        engines[label] = engine
    ys: dict[str, list[float]] = {label: [] for label in engines}
    for x in initial:
        y = f(x)
        for label, engine in engines.items():
            engine.observe(x, y)
            ys[label].append(y)
    evaluations = 0
    original = acquisition._OnUnitCube.forward

    def counted(self: Any, X: torch.Tensor) -> torch.Tensor:
        nonlocal evaluations
        evaluations += 1
        return original(self, X)

    times: dict[str, list[float]] = {label: [] for label in engines}
    counts: dict[str, list[int]] = {label: [] for label in engines}
    acquisition._OnUnitCube.forward = counted  # type: ignore[method-assign]
    try:
        for k in range(steps):
            for label in (list(engines) if k % 2 == 0 else list(engines)[::-1]):
                evaluations = 0
                t0 = time.perf_counter()
                x = engines[label].suggest()
                times[label].append(time.perf_counter() - t0)
                counts[label].append(evaluations)
                y = f(x)
                engines[label].observe(x, y)
                ys[label].append(y)
    finally:
        acquisition._OnUnitCube.forward = original  # type: ignore[method-assign]
    n0 = len(initial)
    best = {label: [min(v[: n0 + k]) for k in range(steps + 1)] for label, v in ys.items()}  # step 0: initial
    print(f"  {prior} seed {seed}: " + ", ".join(
        f"{label} {statistics.median(times[label]):.2f} s, best {best[label][-1]:.0f} µm" for label in engines),
        flush=True)
    return {"prior": prior, "seed": seed, "best": best, "step_s": times, "evaluations": counts,
            "load": common.load()}


def summary(results: dict) -> dict[str, Any]:
    out = {}
    for prior in PRIORS:
        runs = [r for r in results["runs"] if r["prior"] == prior]
        if not runs:
            continue
        steps = len(runs[0]["best"]["loose"]) - 1
        labels = ("scipy", "loose")
        out[prior] = {
            "median_step_s": {t: statistics.median(s for r in runs for s in r["step_s"][t]) for t in labels},
            "median_evaluations": {t: statistics.median(c for r in runs for c in r["evaluations"][t]) for t in labels},
            "at": {k: {"median": {t: statistics.median(r["best"][t][k] for r in runs) for t in labels},
                       **compare([r["best"]["loose"][k] for r in runs], [r["best"]["scipy"][k] for r in runs],
                                 maximize=False)}
                   for k in (5, 10, 20) if k <= steps},
            "runs": len(runs),
            "load": [min(r["load"] for r in runs), max(r["load"] for r in runs)],
        }
    return out


def table(results: dict) -> str:
    s = results["summary"]
    lines = ["| prior | runs | suggest, scipy's ftol → loose | acquisition evaluations | median best-seen, step: "
             "scipy's → loose (paired Wilcoxon p, loose better / tied) | load |", "|---|---|---|---|---|---|"]
    for prior, r in s.items():
        cells = "; ".join(
            f"{k}: {a['median']['scipy']:.0f} → {a['median']['loose']:.0f} µm "
            f"(p = {a['p_wilcoxon']:.2g}, {a['better']}/{a['tied']})" if a["p_wilcoxon"] is not None else
            f"{k}: {a['median']['scipy']:.0f} → {a['median']['loose']:.0f} µm (all tied)"
            for k, a in r["at"].items())
        step_s, evaluations = r["median_step_s"], r["median_evaluations"]
        lines.append(f"| {prior} | {r['runs']} | {step_s['scipy']:.2f} → {step_s['loose']:.2f} s | "
                     f"{evaluations['scipy']:.0f} → {evaluations['loose']:.0f} | {cells} | "
                     f"{r['load'][0]:.1f}–{r['load'][1]:.1f} |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    from benchmarks.campaign.stats import band

    fig, axes = common.subplots(1, len(results["summary"]), figsize=(5.5 * len(results["summary"]), 4.2), squeeze=False)
    for ax, prior in zip(axes[0], results["summary"]):
        runs = [r for r in results["runs"] if r["prior"] == prior]
        for label, name in (("scipy", "scipy's ftol 2.2e-9"), ("loose", f"ftol {results['meta']['ftol']:g}")):
            b = band([r["best"][label] for r in runs])
            steps = range(len(b["median"]))
            ax.plot(steps, b["median"], label=name)
            ax.fill_between(steps, b["low"], b["high"], alpha=0.2)
        ax.set(xlabel="BO step", ylabel="best seen f, µm", yscale="log", title=f"{prior} prior, {len(runs)} runs")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    common.save_figure(fig, path,
                       "Acquisition tolerance: median and 5–95 % band (9-D injector config, physics simulator)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=15)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--priors", nargs="+", default=list(PRIORS), choices=PRIORS)
    parser.add_argument("--ftol", type=float, default=1e-6, help="the loose tolerance (default 1e-6)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true", help="only redraw the figure and table from --out")
    args = parser.parse_args(argv)
    from service.logs import configure_logging

    configure_logging(level="WARNING")
    torch.set_num_threads(1)
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        cfg, started = common.config(9), time.time()
        runs = [run(cfg, prior, seed, args.steps, args.ftol) for prior in args.priors for seed in range(args.seeds)]
        results = {"meta": {**common.machine(), "ftol": args.ftol, "wall_s": time.time() - started}, "runs": runs}
        results["summary"] = summary(results)
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
