"""`heron bench constrained`: constrained tuning on the injector, constant vs NN-prior constraint models.

The machine is the 9-D sim-to-machine world (the shipped surrogate behind the documented mild
mismatch, 2 % relative noise on its outputs); both arms use the nominal surrogate as the objective's
prior. The constraint is the normalized horizontal emittance εn,x (µm) below a limit chosen from the
machine's own landscape: the median εn,x of the best 5 % (by f) of uniform random settings, so that
half of the best region is infeasible. The arms differ only in the constraint model's prior mean:
constant, or the nominal surrogate's εn,x (correlation-adaptive weight, w0 = 0.2).

Per run and step it records f, εn,x and whether the limit held; it reports the best *feasible* f per
step (median and 5–95 % band; a run with no feasible point yet counts as the landscape's worst f) and
the violations per run (over the BO steps), each arm against the constant one with paired Wilcoxon
p-values (run i of both arms shares its seed: initial points, noise, engine seed).

    heron bench constrained --runs 30 --steps 20 [--workers 2]
"""

from __future__ import annotations

import functools
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from benchmarks.campaign.spec import World, run_seed
from benchmarks.output import default

NAME = "constrained"
OUTPUT, EXPRESSION = "norm_emit_x", "ex * 1e6"  # the constraint: εn,x in µm
BEST_FRACTION, INFEASIBLE_FRACTION = 0.05, 0.5  # the limit: half of the best 5 % of the box is infeasible
LANDSCAPE_SAMPLES, N_INITIAL, NOISE = 20000, 3, 0.02
CORRELATION = {"kind": "correlation", "w0": 0.2, "initial": 1.0}


@dataclass(frozen=True)
class ConstrainedArm:
    label: str
    constraint_prior: bool  # the nominal surrogate's εn,x as the constraint's prior mean


ARMS = (ConstrainedArm("constant constraint prior", False), ConstrainedArm("NN constraint prior", True))


@functools.cache
def world() -> World:
    from benchmarks.campaign.scenarios import _sim_to_machine

    return _sim_to_machine("mild")


def constraint_module(w: World, model: Any) -> torch.nn.Module:
    from service.engine import ObjectivePrior

    return ObjectivePrior(model, w.variable_names, w.constants, {"ex": OUTPUT}, EXPRESSION)


@functools.cache
def landscape(seed: int = 0) -> dict[str, Any]:
    """The machine's f and εn,x on uniform random settings; the limit, and what it excludes."""
    w = world()
    lo, hi = w.bounds()
    g = torch.Generator().manual_seed(seed)
    x = lo + (hi - lo) * torch.rand(LANDSCAPE_SAMPLES, len(lo), generator=g, dtype=torch.float64)
    with torch.no_grad():
        f = w.objective_prior(w.machine)(x)
        e = constraint_module(w, w.machine)(x)
    best = f <= torch.quantile(f, BEST_FRACTION)
    limit = float(torch.quantile(e[best], 1.0 - INFEASIBLE_FRACTION))
    feasible = e < limit
    return {"samples": LANDSCAPE_SAMPLES, "seed": seed, "limit_um": limit,
            "best_region": f"best {BEST_FRACTION:.0%} of f (f ≤ {float(torch.quantile(f, BEST_FRACTION)):.4g} mm)",
            "infeasible_in_best_region": float((~feasible[best]).double().mean()),
            "infeasible_in_box": float((~feasible).double().mean()),
            "best_f_sampled": float(f.min()), "best_feasible_f_sampled": float(f[feasible].min()),
            "worst_f_sampled": float(f.max())}


def problem(limit: float) -> Any:
    from service.problem import Constraint, Problem

    w = world()
    return Problem(variables=w.problem.variables, objective=w.problem.objective,
                   constraints=[Constraint(name="emit_x", pv=OUTPUT, below=limit)])


def run_one(arm: ConstrainedArm, run: int, steps: int, base_seed: int = 0) -> dict[str, Any]:
    """3 random initial points, then `steps` suggest → measure → observe, f and εn,x measured alike."""
    from benchmarks.campaign.loop import Measure
    from benchmarks.campaign.scenarios import _shipped
    from service.engine import Engine

    torch.set_num_threads(1)
    w, land = world(), landscape()
    seed = run_seed(NAME, run, base_seed)
    measure = Measure(w.machine, w.variable_names, w.constants, w.aliases, w.expression, noise=NOISE, seed=seed)
    column = w.machine.output_names.index(OUTPUT)
    nominal = _shipped("injector")
    engine = Engine(problem(land["limit_um"]), prior=w.objective_prior(nominal), seed=seed,
                    constraint_priors={"emit_x": constraint_module(w, nominal)} if arm.constraint_prior else None,
                    constraint_weights={"emit_x": CORRELATION})
    lo, hi = w.bounds()
    g = torch.Generator().manual_seed(seed)
    initial = lo + (hi - lo) * torch.rand(N_INITIAL, len(lo), generator=g, dtype=torch.float64)
    ys, cs, suggest_s = [], [], []
    started = time.perf_counter()
    for i in range(N_INITIAL + steps):
        if i < N_INITIAL:
            x = dict(zip(w.variable_names, initial[i].tolist()))
        else:
            t0 = time.perf_counter()
            x = engine.suggest()
            suggest_s.append(time.perf_counter() - t0)
            engine.fit_ahead()  # what the daemon's engine worker does while the machine measures
        sample = measure(x)
        c = float(sample.outputs[column]) * 1e6
        engine.observe(x, sample.objective, {"emit_x": c})
        ys.append(sample.objective)
        cs.append(c)
    st = engine.state.constraints[0]
    held = [c < land["limit_um"] for c in cs]
    return {"arm": arm.label, "run": run, "seed": seed, "y": ys, "emit_x": cs, "held": held,
            "best_feasible": best_feasible(ys, held)[N_INITIAL - 1:],
            "violations": sum(not h for h in held[N_INITIAL:]),
            "suggest_s": suggest_s, "constraint_r": st.prior_r, "constraint_mae": st.prior_mae,
            "constraint_w": st.prior_w, "wall_s": time.perf_counter() - started}


def best_feasible(ys: list[float], held: list[bool]) -> list[float | None]:
    """Running minimum of f over the feasible evaluations (None until one is feasible)."""
    out: list[float | None] = []
    best: float | None = None
    for y, ok in zip(ys, held):
        if ok and (best is None or y < best):
            best = y
        out.append(best)
    return out


def _task(label: str, run: int, steps: int, base_seed: int) -> dict[str, Any]:
    from benchmarks.campaign.runner import _quiet_worker

    _quiet_worker()
    try:
        return run_one(next(a for a in ARMS if a.label == label), run, steps, base_seed)
    except Exception:  # noqa: BLE001 - reported in the results, the other runs go on
        return {"arm": label, "run": run, "error": traceback.format_exc()}


def run_campaign(runs: int, steps: int, workers: int = 2, scheduler: str | None = None,
                 base_seed: int = 0) -> list[dict[str, Any]]:
    grid = [(a.label, run) for run in range(runs) for a in ARMS]
    results: list[dict[str, Any]] = []
    with tqdm(total=len(grid), desc=NAME, unit="run") as bar:
        if workers == 0 and not scheduler:
            for label, run in grid:
                results.append(_task(label, run, steps, base_seed))
                bar.update()
        else:
            from distributed import as_completed

            from benchmarks.campaign.runner import dask_client

            with dask_client(scheduler, workers) as client:
                futures = [client.submit(_task, label, run, steps, base_seed, pure=False) for label, run in grid]
                for future in as_completed(futures):
                    results.append(future.result())
                    bar.update()
    labels = [a.label for a in ARMS]
    return sorted(results, key=lambda r: (labels.index(r["arm"]), r["run"]))


def summarise(results: list[dict[str, Any]], steps: int) -> dict[str, Any]:
    """Per arm: best feasible f per step (median, band), violations per run; tests against the constant arm."""
    from benchmarks.campaign.stats import band, compare

    worst = landscape()["worst_f_sampled"]
    ok = [r for r in results if "error" not in r]
    by_arm = {a.label: sorted((r for r in ok if r["arm"] == a.label), key=lambda r: r["run"]) for a in ARMS}
    curves = {label: np.array([[worst if b is None else b for b in r["best_feasible"]] for r in mine])
              for label, mine in by_arm.items() if mine}
    base = ARMS[0].label
    table_steps = sorted({s for s in (1, 5, 10, 20, steps) if s <= steps})
    arms = {}
    for label, mine in by_arm.items():
        if not mine:
            continue
        v = np.array([r["violations"] for r in mine])
        row: dict[str, Any] = {
            "runs": len(mine), "curve": band(curves[label].tolist()),
            "violations": {"per_run": v.tolist(), "median": float(np.median(v)), "mean": float(v.mean()),
                           "total": int(v.sum())},
            "no_feasible_point": {str(s): int(sum(r["best_feasible"][s] is None for r in mine)) for s in table_steps},
            "suggest_s_median": float(np.median([t for r in mine for t in r["suggest_s"]])),
            "constraint_r_median": _median([r["constraint_r"] for r in mine]),
            "constraint_mae_median": _median([r["constraint_mae"] for r in mine]),
            "constraint_w_median": _median([r["constraint_w"] for r in mine]),
        }
        if label != base and by_arm[base]:
            row["vs_constant"] = {
                "best_feasible": {str(s): compare(curves[label][:, s], curves[base][:, s], maximize=False)
                                  for s in table_steps},
                "violations": compare(v, np.array([r["violations"] for r in by_arm[base]]), maximize=False),
            }
        arms[label] = row
    return {"table_steps": table_steps, "arms": arms, "failed": len(results) - len(ok)}


def _median(values: list[float | None]) -> float | None:
    defined = [v for v in values if v is not None]
    return float(np.median(defined)) if defined else None


def plot(document: dict[str, Any], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary, land = document["summary"], document["landscape"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    labels = list(summary["arms"])
    for i, (label, row) in enumerate(summary["arms"].items()):
        c = row["curve"]
        s = np.arange(len(c["median"]))
        ax1.plot(s, c["median"], color=f"C{i}", lw=2, label=f"{label} (median, {row['runs']} runs)")
        ax1.fill_between(s, c["low"], c["high"], color=f"C{i}", alpha=0.2)
    ax1.axhline(land["best_feasible_f_sampled"], color="k", ls=":", lw=1,
                label=f"best feasible f of {land['samples']} random settings")
    ax1.set_yscale("log")
    ax1.set_xlabel("BO step (0: the 3 initial points)")
    ax1.set_ylabel("best feasible f (mm)")
    ax1.set_title(f"injector 9-D, εn,x < {land['limit_um']:.3f} µm; band 5–95 %")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3, which="both")
    v = [summary["arms"][label]["violations"]["per_run"] for label in labels]
    ax2.boxplot(v, showmeans=True)
    ax2.set_xticks(range(1, len(labels) + 1), [label.replace(" constraint prior", "\nconstraint prior")
                                               for label in labels])
    ax2.set_ylabel(f"violations per run (of {document['config']['steps']} steps)")
    p = summary["arms"][labels[-1]].get("vs_constant", {}).get("violations", {}).get("p_wilcoxon")
    ax2.set_title(f"paired Wilcoxon p = {p:.3g}" if p is not None else "violations")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def table(document: dict[str, Any]) -> str:
    summary, land, cfg = document["summary"], document["landscape"], document["config"]
    steps = summary["table_steps"]
    lines = [
        "# Constrained tuning: constant vs NN-prior constraint models",
        "",
        f"Injector 9-D sim-to-machine world (mild mismatch, {NOISE:.0%} noise), objective prior: the nominal "
        f"surrogate for both arms. Constraint εn,x < {land['limit_um']:.4f} µm: "
        f"{land['infeasible_in_best_region']:.0%} of the {land['best_region']} and "
        f"{land['infeasible_in_box']:.0%} of the box are infeasible ({land['samples']} uniform settings, seed "
        f"{land['seed']}); best f sampled {land['best_f_sampled']:.4g} mm, best feasible "
        f"{land['best_feasible_f_sampled']:.4g} mm.",
        "",
        f"{cfg['runs']} runs × {cfg['steps']} steps per arm, {N_INITIAL} random initial points per run seed; "
        f"EI (constrained LogEI). Wall {document['wall_s']:.0f} s on {document['machine']}.",
        "",
        "| arm | " + " | ".join(f"best feasible f @ {s} (median [5–95 %])" for s in steps)
        + " | violations / run (median, mean) | runs without a feasible point @ " + str(steps[-1])
        + " | constraint prior r / MAE / w (median, end of run) | suggest (s, median) |",
        "|---|" + "---|" * (len(steps) + 4),
    ]
    for label, row in summary["arms"].items():
        c = row["curve"]
        cells = [f"{c['median'][s]:.3g} [{c['low'][s]:.3g}–{c['high'][s]:.3g}]" for s in steps]
        v = row["violations"]
        q = (f"{_fmt(row['constraint_r_median'])} / {_fmt(row['constraint_mae_median'])} / "
             f"{_fmt(row['constraint_w_median'])}")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {v['median']:g}, {v['mean']:.2f} | "
                     f"{row['no_feasible_point'][str(steps[-1])]} | {q} | {row['suggest_s_median']:.2f} |")
    lines += ["", "Paired Wilcoxon (two-sided) against the constant constraint prior, run i against run i:", ""]
    for label, row in summary["arms"].items():
        if "vs_constant" not in row:
            continue
        vs = row["vs_constant"]
        parts = [f"best feasible f @ {s}: p = {_fmt(vs['best_feasible'][str(s)]['p_wilcoxon'])} "
                 f"(better in {vs['best_feasible'][str(s)]['better']}/{vs['best_feasible'][str(s)]['n']})"
                 for s in steps]
        viol = vs["violations"]
        parts.append(f"violations: p = {_fmt(viol['p_wilcoxon'])} (fewer in {viol['better']}/{viol['n']}, "
                     f"tied {viol['tied']})")
        lines.append(f"- {label}: " + "; ".join(parts))
    return "\n".join(lines) + "\n"


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def write(results: list[dict[str, Any]], config: dict[str, Any], wall_s: float, out: Path | None = None
          ) -> dict[str, Path]:
    from benchmarks.campaign.provenance import git_commit, machine_info, versions

    folder = out or default(NAME)
    folder.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    document = {"config": config, "landscape": landscape(), "summary": summarise(results, config["steps"]),
                "wall_s": wall_s, "machine": _describe(info), "machine_info": info, "versions": versions(),
                "commit": git_commit(), "runs": results}
    (folder / "results.json").write_text(json.dumps(document, indent=1))
    return render(document, folder)


def render(document: dict[str, Any], folder: Path) -> dict[str, Path]:
    paths = {"json": folder / "results.json", "png": plot(document, folder / "best_feasible.png"),
             "md": folder / "table.md"}
    paths["md"].write_text(table(document))
    return paths


def _describe(info: dict[str, Any]) -> str:
    import os

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return f"{info['cpu']} ({info['cpu_count']} cores, shared; load average {load} at the end)"
