"""suggest() wall time at d = 13 free variables, constant prior vs an injector-sized NN prior.

Each timed call is a steady-state step: the engine holds n − 1 evaluations and has already suggested
once (so its hyperparameters are warm, as in a run), then observes the n-th point, and suggest() is
timed; that includes the GP fit, the prior's own optimization and the acquisition optimization.

It is measured at 2 and at 1 torch intra-op threads (EngineSettings.threads; the engine's default
is 1, because on the shared 2-core box 2 threads were many times slower).

    python -m benchmarks.engine_speed [--repeats 7] [--threads 2 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from models.base import Channel
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from service.engine import Engine, EngineSettings, Objective, ObjectivePrior, Problem, Variable
from service.logs import configure_logging

RESULTS = Path(__file__).parent / "results" / "engine_speed.json"
SIZES = (5, 20, 50, 100)
N_INPUTS, N_FIXED = 16, 3
# The LCLS injector surrogate's shape: nine hidden layers up to 300 wide, ELU, dropout after 2nd-7th.
SPEC = MLPSpec(
    n_inputs=N_INPUTS,
    n_outputs=5,
    hidden=(300, 300, 300, 300, 300, 200, 100, 100, 50),
    activation="elu",
    dropout=0.05,
    dropout_after=(2, 3, 4, 5, 6, 7),
)
OBJECTIVE = "sqrt(sx**2 + sy**2) + abs(sx - sy)"


def injector_sized_prior(seed: int = 0) -> ObjectivePrior:
    torch.manual_seed(seed)  # random weights: only the size matters here
    inputs = [Channel(name=f"x{i}", unit="", low=0.0, high=1.0, default=0.5) for i in range(N_INPUTS)]
    outputs = [Channel(name=f"y{i}", unit="", low=0.0, high=1.0, default=0.0) for i in range(SPEC.n_outputs)]
    ones, zeros = torch.ones(N_INPUTS), torch.zeros(N_INPUTS)
    surrogate = SurrogateModel(inputs, outputs, SPEC, zeros, ones, torch.zeros(5), torch.ones(5))
    return ObjectivePrior(surrogate, [c.name for c in inputs], {}, {"sx": "y0", "sy": "y1"}, OBJECTIVE)


def problem() -> Problem:
    variables = [
        Variable(name=f"x{i}", low=0.5, high=0.5)
        if i < N_FIXED
        else Variable(name=f"x{i}", low=0.0, high=1.0, max_travel=0.2)
        for i in range(N_INPUTS)
    ]
    return Problem(variables=variables, objective=Objective(name="f", direction="minimize"))


def objective(x: torch.Tensor) -> torch.Tensor:
    """A smooth 13-D test objective for the data (its values, not its optimum, matter here)."""
    z = x[..., N_FIXED:] - 0.3
    return (z**2 * torch.linspace(1.0, 3.0, z.shape[-1], dtype=x.dtype)).sum(-1) + 0.3 * torch.sin(6 * z[..., 0])


def time_step(n: int, prior: ObjectivePrior | None, seed: int, threads: int) -> tuple[float, float, float]:
    """(suggest s, fit s, acquisition s) of one steady-state step at n observations."""
    p = problem()
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, N_INPUTS, generator=g, dtype=torch.float64)
    x[:, :N_FIXED] = 0.5
    y = objective(x)
    evaluations = [(p.as_dict(xi.tolist()), float(yi)) for xi, yi in zip(x[:-1], y[:-1])]
    engine = Engine.from_evaluations(p, evaluations, prior=prior, seed=seed, settings=EngineSettings(threads=threads))
    engine.suggest()  # the previous step: warms the hyperparameters
    engine.observe(p.as_dict(x[-1].tolist()), float(y[-1]))
    t0 = time.perf_counter()
    engine.suggest()
    wall = time.perf_counter() - t0
    state = engine.state
    return wall, state.fit_s, state.acq_s


def measure(threads: int, repeats: int) -> list[dict]:
    priors = {"constant": None, "nn": injector_sized_prior()}
    rows = []
    print(f"\nsuggest() at d = 13, median of {repeats} steady-state steps, {threads} torch thread(s)")
    print(f"{'prior':>8} {'n':>4} {'suggest s':>10} {'fit s':>8} {'acq s':>8} {'max s':>8}")
    for name, prior in priors.items():
        for n in SIZES:
            walls, fits, acqs = zip(*(time_step(n, prior, seed, threads) for seed in range(repeats)))
            row = {
                "threads": threads,
                "prior": name,
                "n": n,
                "median_s": statistics.median(walls),
                "max_s": max(walls),
                "median_fit_s": statistics.median(fits),
                "median_acq_s": statistics.median(acqs),
                "all_s": list(walls),
            }
            rows.append(row)
            print(
                f"{name:>8} {n:>4} {row['median_s']:>10.3f} {row['median_fit_s']:>8.3f} "
                f"{row['median_acq_s']:>8.3f} {row['max_s']:>8.3f}"
            )
    target = next(r for r in rows if r["prior"] == "nn" and r["n"] == 50)["median_s"]
    print(f"target, NN prior at n = 50: median {target:.3f} s, {'met' if target <= 0.3 else 'NOT met'} (≤ 0.3 s)")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[2, 1], help="EngineSettings.threads values to measure"
    )
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    configure_logging(level="WARNING")
    load_at_start = os.getloadavg()[0]  # the engine's per-step debug lines would bury the table
    rows = [row for threads in args.threads for row in measure(threads, args.repeats)]
    meta = {
        "repeats": args.repeats,
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_1min_at_start": load_at_start,
        "load_average_1min_at_end": os.getloadavg()[0],
        "note": "2-core CPU box: a load average above 2 means the timings include waiting for a core",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
