"""One acquisition evaluation, eager against torch.compile: what compiling would buy a step (issue 13).

An acquisition evaluation with the shipped prior is some 300 small torch operations (the closed-form
posterior, the prior's network and transforms, log EI) at a few microseconds each, and L-BFGS-B makes
about a hundred of them per step. torch.compile (inductor, CPU) fuses them. This measures, for the
injector_9d config's step at n evaluations (uniform random points measured on the physics simulator,
as in benchmarks.speed.suggest), the acquisition the engine hands to its optimizer: forward and
gradient at a batch of 8 points of the step's box (the batched local searches' shape), eager and
compiled, median over --repeats calls; the compiled version's first call (the compile, or a recompile
for a new n), or the error where dynamo cannot trace the prior; and how far its value and gradient
lie from eager's. Nothing in the engine compiles:
this is the measurement behind that choice.

    python -m benchmarks.speed.compiled [--priors shipped constant] [--sizes 20 50 100] [--repeats 300]
    python -m benchmarks.speed.compiled --replot
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import torch

from benchmarks.speed import common

OUT = common.RESULTS / "compiled.json"
BATCH = 8


def step_acquisition(cfg: Any, model: Any, truth: Any, n: int) -> tuple[Any, torch.Tensor]:
    """The acquisition function of the engine's step at n evaluations and that step's box (physical)."""
    import service.engine.engine as engine_module
    from service.daemon import wiring

    x = common.uniform_points(cfg, n, cfg.seed)
    with torch.no_grad():
        y = truth(x)
    engine = wiring.engine_of(cfg, model, [(cfg.problem.as_dict(xi.tolist()), float(yi)) for xi, yi in zip(x, y)])
    with mock.patch.object(engine_module, "maximize", wraps=engine_module.maximize) as handed:
        engine.suggest()
    acq, box = handed.call_args.args[:2]
    return acq, box


def value_and_gradient(fn: Callable[[torch.Tensor], torch.Tensor]) -> Callable[[torch.Tensor], tuple]:
    def evaluate(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.detach().clone().requires_grad_(True)
        value = fn(x)
        (gradient,) = torch.autograd.grad(value.sum(), x)
        return value.detach(), gradient

    return evaluate


def per_call_ms(evaluate: Callable, x: torch.Tensor, repeats: int) -> float:
    for _ in range(20):
        evaluate(x)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        evaluate(x)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def measure(priors: list[str], sizes: list[int], repeats: int, workdir: Path) -> list[dict]:
    cfg = common.config(9).model_copy(update={"seed": 0})
    truth = common.truth(cfg)
    rows = []
    for kind in priors:
        model = common.prior_model(kind, workdir)
        for n in sizes:
            acq, box = step_acquisition(cfg, model, truth, n)
            g = torch.Generator().manual_seed(n)
            x = box[0] + torch.rand(BATCH, 1, box.shape[1], generator=g, dtype=torch.float64) * (box[1] - box[0])
            eager = value_and_gradient(acq)
            # each step's acquisition is a new object; dynamo's cache is per code, so a later one that
            # passes the guards reuses the compiled graph: the first call's time shows recompiles
            compiled = value_and_gradient(torch.compile(acq.forward, dynamic=True))
            row: dict[str, Any] = {"prior": kind, "n": n, "load": common.load(),
                                   "eager_ms": per_call_ms(eager, x, repeats)}
            t0 = time.perf_counter()
            try:
                value, gradient = compiled(x)
            except Exception as err:  # noqa: BLE001 - a prior dynamo cannot trace is a result, not a crash
                row["compile_error"] = f"{type(err).__name__}: {str(err).splitlines()[0]}"
            else:
                first = time.perf_counter() - t0
                value_0, gradient_0 = eager(x)
                row.update(first_call_s=first, compiled_ms=per_call_ms(compiled, x, repeats),
                           value_max_abs_diff=float((value - value_0).abs().max()),
                           value_max_abs=float(value_0.abs().max()),
                           gradient_rel_diff=float((gradient - gradient_0).norm() / gradient_0.norm()))
            rows.append(row)
            print(json.dumps(rows[-1]), flush=True)
    return rows


def table(results: dict) -> str:
    lines = ["| prior | n | eager | compiled | speed-up | first compiled call | value: max abs diff (of max abs) "
             "| gradient: relative diff | load |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        if "compile_error" in r:
            lines.append(f"| {r['prior']} | {r['n']} | {r['eager_ms']:.2f} ms | fails: {r['compile_error']} "
                         f"| | | | | {r['load']:.1f} |")
            continue
        lines.append(f"| {r['prior']} | {r['n']} | {r['eager_ms']:.2f} ms | {r['compiled_ms']:.2f} ms "
                     f"| {r['eager_ms'] / r['compiled_ms']:.1f}x | {r['first_call_s']:.1f} s "
                     f"| {r['value_max_abs_diff']:.1e} ({r['value_max_abs']:.3g}) | {r['gradient_rel_diff']:.1e} "
                     f"| {r['load']:.1f} |")
    m = results["machine"]
    lines += ["", f"Forward and gradient at {BATCH} points, median of {results['repeats']} calls, one thread; "
              f"{m['cpu']}, torch {m['torch']}, commit {m['commit']}."]
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    fig, ax = common.subplots(figsize=(6.4, 3.6))
    for kind, marker in zip(common.PRIORS, "so^"):
        rows = [r for r in results["rows"] if r["prior"] == kind and "compile_error" not in r]
        if not rows:
            continue
        n = [r["n"] for r in rows]
        line = ax.plot(n, [r["eager_ms"] for r in rows], marker=marker, label=f"{kind}, eager")[0]
        ax.plot(n, [r["compiled_ms"] for r in rows], marker=marker, ls="--", color=line.get_color(),
                label=f"{kind}, torch.compile")
    ax.set(xlabel="evaluations n", ylabel="ms per evaluation (forward + gradient)", ylim=(0, None))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    common.save_figure(fig, path, f"One acquisition evaluation at {BATCH} points, injector_9d")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--priors", nargs="+", default=["shipped", "constant"], choices=common.PRIORS)
    parser.add_argument("--sizes", nargs="+", type=int, default=[20, 50, 100])
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true")
    args = parser.parse_args(argv)
    from service.logs import configure_logging

    configure_logging(level="WARNING")  # the engine's per-step debug lines would bury the table
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        torch.set_num_threads(1)  # as the engine's worker runs (EngineSettings.threads)
        results = {"machine": common.machine(), "repeats": args.repeats}
        with tempfile.TemporaryDirectory() as workdir:
            results["rows"] = measure(args.priors, args.sizes, args.repeats, Path(workdir))
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
