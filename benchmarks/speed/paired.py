"""Two engine settings in paired runs: what a setting costs and buys in suggest() time and best-seen.

The 9-D injector run config (service/share/configs/injector_9d.yaml: its bounds, max-travel box and
correlation-adaptive weight), measured on the injector's physics simulator through the config's
objective (so the shipped prior is good, not perfect). Per seed, one run of each arm starts from the
same three initial points and takes `steps` steps, one step of each in turn so both see the same
load; with the shipped prior and the constant prior (or `foreign`, the same network as a lab's
lume-torch file: benchmarks.speed.common). Reported: median suggest() time,
evaluations of the acquisition per step, and the median best-seen at steps 5, 10 and 20 with the
paired Wilcoxon p-value (run i against run i) of the second arm against the first.
Its studies: benchmarks.speed.tolerance, .fit_ahead, .restarts and .line_search.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from benchmarks.campaign.stats import band, compare
from benchmarks.speed import common

PRIORS = ("shipped", "constant", "foreign")  # see benchmarks.speed.common


@dataclass(frozen=True)
class Arm:
    label: str  # the key in results.json
    legend: str
    settings: Any  # service.engine.EngineSettings
    fit_ahead: bool = False  # call Engine.fit_ahead() after each suggest(), untimed, as the daemon's worker does


def run(cfg: Any, prior: str, seed: int, steps: int, arms: tuple[Arm, Arm]) -> dict[str, Any]:
    from service.daemon import wiring
    from service.engine import acquisition

    f = common.measure(cfg, common.truth(cfg))
    with tempfile.TemporaryDirectory() as workdir:
        model = common.prior_model(prior, Path(workdir))
    cfg, initial = common.seeded(cfg, seed)
    engines = {}
    for arm in arms:
        engine = wiring.engine_of(cfg, model)
        engine.settings = arm.settings
        engines[arm.label] = engine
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
            for arm in (arms if k % 2 == 0 else arms[::-1]):
                engine = engines[arm.label]
                evaluations = 0
                t0 = time.perf_counter()
                x = engine.suggest()
                times[arm.label].append(time.perf_counter() - t0)
                counts[arm.label].append(evaluations)
                if arm.fit_ahead:
                    engine.fit_ahead()
                y = f(x)
                engine.observe(x, y)
                ys[arm.label].append(y)
    finally:
        acquisition._OnUnitCube.forward = original  # type: ignore[method-assign]
    n0 = len(initial)
    best = {label: [min(v[: n0 + k]) for k in range(steps + 1)] for label, v in ys.items()}  # step 0: initial
    print(f"  {prior} seed {seed}: " + ", ".join(
        f"{label} {statistics.median(times[label]):.2f} s, best {best[label][-1]:.0f} µm" for label in engines),
        flush=True)
    return {"prior": prior, "seed": seed, "best": best, "step_s": times, "evaluations": counts,
            "load": common.load()}


def summary(results: dict, labels: tuple[str, str]) -> dict[str, Any]:
    base, variant = labels
    out = {}
    for prior in PRIORS:
        runs = [r for r in results["runs"] if r["prior"] == prior]
        if not runs:
            continue
        steps = len(runs[0]["best"][variant]) - 1
        out[prior] = {
            "median_step_s": {t: statistics.median(s for r in runs for s in r["step_s"][t]) for t in labels},
            "median_evaluations": {t: statistics.median(c for r in runs for c in r["evaluations"][t]) for t in labels},
            "at": {k: {"median": {t: statistics.median(r["best"][t][k] for r in runs) for t in labels},
                       **compare([r["best"][variant][k] for r in runs], [r["best"][base][k] for r in runs],
                                 maximize=False)}
                   for k in (5, 10, 20) if k <= steps},
            "runs": len(runs),
            "load": [min(r["load"] for r in runs), max(r["load"] for r in runs)],
        }
    return out


def table(results: dict, labels: tuple[str, str]) -> str:
    base, variant = labels
    lines = [f"| prior | runs | suggest, {base} → {variant} | acquisition evaluations | median best-seen, step: "
             f"{base} → {variant} (paired Wilcoxon p, {variant} better / tied) | load |", "|---|---|---|---|---|---|"]
    for prior, r in results["summary"].items():
        cells = "; ".join(
            f"{k}: {a['median'][base]:.0f} → {a['median'][variant]:.0f} µm "
            f"(p = {a['p_wilcoxon']:.2g}, {a['better']}/{a['tied']})" if a["p_wilcoxon"] is not None else
            f"{k}: {a['median'][base]:.0f} → {a['median'][variant]:.0f} µm (all tied)"
            for k, a in r["at"].items())
        step_s, evaluations = r["median_step_s"], r["median_evaluations"]
        lines.append(f"| {prior} | {r['runs']} | {step_s[base]:.2f} → {step_s[variant]:.2f} s | "
                     f"{evaluations[base]:.0f} → {evaluations[variant]:.0f} | {cells} | "
                     f"{r['load'][0]:.1f}–{r['load'][1]:.1f} |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path, legends: dict[str, str], title: str) -> None:
    panels = len(results["summary"])  # one panel is widened to fit the title
    fig, axes = common.subplots(1, panels, figsize=(max(5.5 * panels, 8.5), 4.2), squeeze=False)
    for ax, prior in zip(axes[0], results["summary"]):
        runs = [r for r in results["runs"] if r["prior"] == prior]
        for label, legend in legends.items():
            b = band([r["best"][label] for r in runs])
            steps = range(len(b["median"]))
            ax.plot(steps, b["median"], label=legend)
            ax.fill_between(steps, b["low"], b["high"], alpha=0.2)
        ax.set(xlabel="BO step", ylabel="best seen f, µm", yscale="log", title=f"{prior} prior, {len(runs)} runs")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    common.save_figure(fig, path, f"{title}: median and 5–95 % band (9-D injector config, physics simulator)")


def _process_setup() -> None:
    """One thread per process (the daemon's engine worker runs so) and only warnings logged."""
    from service.logs import configure_logging

    configure_logging(level="WARNING")
    torch.set_num_threads(1)


def main(
    argv: list[str] | None,
    doc: str,
    out: Path,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    arms_of: Callable[[argparse.Namespace], tuple[Arm, Arm]],
    title: str,
) -> int:
    """A study's command line: run the paired runs (or --replot), save JSON, figure and table."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=15)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--priors", nargs="+", default=["shipped", "constant"], choices=PRIORS)
    parser.add_argument("--workers", type=int, default=1,
                        help="processes, one run each at a time (each arm's steps still alternate within a run)")
    parser.add_argument("--out", type=Path, default=out)
    parser.add_argument("--replot", action="store_true", help="only redraw the figure and table from --out")
    add_arguments(parser)
    args = parser.parse_args(argv)
    _process_setup()
    arms = arms_of(args)
    labels = (arms[0].label, arms[1].label)
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        cfg, started, machine = common.config(9), time.time(), common.machine()
        jobs = [(cfg, prior, seed, args.steps, arms) for prior in args.priors for seed in range(args.seeds)]
        if args.workers > 1:
            spawn = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(args.workers, spawn, initializer=_process_setup) as pool:
                runs = list(pool.map(run, *zip(*jobs)))
        else:
            runs = [run(*job) for job in jobs]
        meta = {k: v for k, v in vars(args).items() if k not in ("out", "replot", "priors", "seeds", "steps")}
        results = {"meta": {**machine, **meta, "wall_s": time.time() - started}, "runs": runs}
        results["summary"] = summary(results, labels)
        common.save(results, args.out)
    legends = {arm.label: arm.legend for arm in arms}
    common.report(results, args.out, lambda r, path: plot(r, path, legends, title), lambda r: table(r, labels))
    return 0
