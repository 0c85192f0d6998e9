"""Fit the injector simulator's free physical parameters to the published surrogate's landscape.

    python -m benchmarks.injector_fit [--designs 400] [--evaluations 150] [--samples 600] [--workers 2]
    python -m benchmarks.injector_fit --emittance --evaluations 300   # εn at the defaults among the targets

Runs ``models.injector.physics_fit.fit`` and writes benchmarks/results/injector-fit/{results.json,
table.md, fit.png}: every trial, the best parameters (the defaults of ``Lattice`` and ``Gun``) and its figures
beside the targets. The benchmark ``injector_landscape`` then measures the fitted simulator on the full
20,000 samples per box. ``--emittance`` fits to EMITTANCE_TARGETS over EMITTANCE_PARAMETERS (the MTE near
the reference's 0.4 eV) and writes benchmarks/results/injector-fit-emittance/: a comparison, not the defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

from benchmarks.campaign.provenance import git_commit, machine_info, versions
from benchmarks.output import default
from models.injector.physics_fit import (
    EMITTANCE_PARAMETERS,
    EMITTANCE_TARGETS,
    PARAMETERS,
    TARGETS,
    FitResult,
    Parameter,
    Targets,
    fit,
    within,
)


def markdown(result: FitResult, meta: dict, parameters: tuple[Parameter, ...], targets: Targets) -> str:
    best = result.best
    ok = within(best.figures, targets)
    lines = [
        "# The injector simulator's physics, fitted to the published surrogate's landscape",
        "",
        (f"{meta['designs']} Sobol designs on {meta['design_samples']} samples per box, then Nelder–Mead "
         f"({len(result.refinement)} evaluations, {meta['samples']} samples per box); {meta['wall_s'] / 60:.1f} min on "
         f"{meta['workers']} workers of a {meta['machine']} (load average {meta['load_average']:.1f} at the end)."),
        "",
        "| parameter | range | fitted | why the range |",
        "|---|---|---|---|",
    ]
    for p in parameters:
        lines.append(f"| {p.name} | {p.low:g}–{p.high:g} | {best.values[p.name]:.4g} | {p.why} |")
    lines += ["", f"Misfit {best.misfit:.4f} (design's best {min(t.misfit for t in result.design):.4f}).", "",
              "| figure | fitted | reference | within (defaults 20 %, quantiles 30 %) |", "|---|---|---|---|"]
    for key, (reference, _) in targets.items():
        lines.append(f"| {key} | {best.figures[key]:.3g} | {reference:.3g} | {'yes' if ok[key] else 'no'} |")
    return "\n".join(lines + [""])


def plot(result: FitResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    design = sorted(t.misfit for t in result.design)
    ax.plot(range(len(design)), design, ".", ms=3, label="Sobol design, sorted")
    best, running = float("inf"), []
    for t in result.refinement:
        best = min(best, t.misfit)
        running.append(best)
    ax.plot(range(len(design), len(design) + len(running)), running, "-", label="Nelder–Mead, best so far")
    ax.set(yscale="log", xlabel="model evaluated", ylabel="misfit", title="Fitting the injector's physics")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=400)
    parser.add_argument("--design-samples", type=int, default=300)
    parser.add_argument("--evaluations", type=int, default=150)
    parser.add_argument("--samples", type=int, default=600)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1, help="of the Sobol design's scrambling")
    parser.add_argument("--emittance", action="store_true",
                        help="εn at the defaults among the targets, the MTE near 0.4 eV")
    parser.add_argument("--out", type=Path, help="default: ./heron-results/injector-fit[-emittance]")
    args = parser.parse_args(argv)
    parameters, targets = (EMITTANCE_PARAMETERS, EMITTANCE_TARGETS) if args.emittance else (PARAMETERS, TARGETS)
    args.out = args.out or default("injector-fit-emittance" if args.emittance else "injector-fit")
    commit, clock = git_commit(), time.perf_counter()
    result = fit(args.designs, args.design_samples, args.evaluations, args.samples, args.seed, args.workers,
                 parameters=parameters, targets=targets)
    meta = {"targets": "emittance" if args.emittance else "landscape",
            "designs": args.designs, "seed": args.seed, "design_samples": args.design_samples, "samples": args.samples,
            "workers": args.workers, "wall_s": time.perf_counter() - clock, "load_average": os.getloadavg()[0],
            "machine": f"{os.cpu_count()}-core {platform.processor() or platform.machine()}",
            "git_commit": commit, "cpu": machine_info()["cpu"], "versions": versions()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(
        {"meta": meta, "best": asdict(result.best), "design": [asdict(t) for t in result.design],
         "refinement": [asdict(t) for t in result.refinement]}, indent=1, allow_nan=True))
    plot(result, args.out / "fit.png")
    table = markdown(result, meta, parameters, targets)
    (args.out / "table.md").write_text(table)
    print(table)
    print("fitted:", {k: round(v, 4) for k, v in result.best.values.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
