"""`heron demo`: the whole service over Channel Access, or (`--engine-only`) the engine alone.

Default: the simulated LCLS injector IOC and the optimizer daemon start as subprocesses on free
loopback ports; a 9-D run with the shipped NN prior is started through the daemon's PVs and followed
live, and the best setting and the run's plot are printed (see `service.daemon.demo`).

`--engine-only`: a short in-process optimization of the injector's 9-variable problem, no Channel
Access. The machine is the project's injector simulator; the objective is the paper's
f = sqrt(σx² + σy²) + |σx − σy| of the OTR2 beam sizes, in mm, minimized from three random initial
settings. The prior is the shipped injector surrogate when there is one, else the constant prior.
"""

from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of `heron demo`; --initial, --seed and --constant apply to --engine-only alone."""
    parser.add_argument("--engine-only", action="store_true", help="the engine alone, in-process, no Channel Access")
    parser.add_argument("--steps", type=int, help="BO steps after the initial points (default 8; engine-only 10)")
    parser.add_argument("--keep-logs", action="store_true", help="keep the IOC's and the daemon's logs")
    parser.add_argument("--initial", type=int, default=3, help="engine-only: random initial points (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="engine-only: seed")
    parser.add_argument("--constant", action="store_true",
                        help="engine-only: use the constant prior even if a surrogate is shipped")


def run(args: argparse.Namespace) -> int:
    """The demo over Channel Access (8 steps by default), or --engine-only in this process (10); the exit status."""
    if not args.engine_only:
        from service.daemon.demo import run_demo

        return run_demo(args.steps or 8, keep=args.keep_logs)
    args.steps = args.steps or 10
    return _engine_only(args)


def _engine_only(args: argparse.Namespace) -> int:
    import torch

    from models.base import MachineModel
    from models.injector import (
        INJECTOR_INPUTS,
        LCLS_OBJECTIVE,
        LCLS_OBJECTIVE_ALIASES,
        NINE_D_RANGES,
        InjectorSimulator,
    )
    from models.io import load_shipped, shipped_path
    from service.engine import Engine, Objective, ObjectivePrior, Problem, Variable

    torch.set_num_threads(1)
    names = list(NINE_D_RANGES)
    units = {c.name: c.unit for c in INJECTOR_INPUTS}
    problem = Problem(
        variables=[Variable(name=n, unit=units[n], low=lo, high=hi) for n, (lo, hi) in NINE_D_RANGES.items()],
        objective=Objective(name="f_mm", direction="minimize"),
    )
    expression = f"({LCLS_OBJECTIVE}) / 1000"  # sizes in µm, f in mm

    def objective_of(model: MachineModel) -> ObjectivePrior:
        return ObjectivePrior(model, names, {}, LCLS_OBJECTIVE_ALIASES, expression)  # other inputs: defaults

    machine = objective_of(InjectorSimulator())
    prior, prior_name = None, "constant prior"
    if not args.constant and shipped_path("injector").exists():
        prior, prior_name = objective_of(load_shipped("injector")), "NN prior: shipped injector surrogate"
    engine = Engine(problem, prior=prior, seed=args.seed)
    print(f"Heron demo: 9-D LCLS injector simulator, minimize f (mm), {prior_name}, EI")

    def measure(x: dict[str, float]) -> float:
        with torch.no_grad():
            return float(machine(torch.tensor([x[n] for n in names], dtype=torch.float64)))

    bounds = torch.tensor(problem.free_bounds(), dtype=torch.float64)
    g = torch.Generator().manual_seed(args.seed)
    print(f"{'step':>4} {'f mm':>8} {'best':>8} {'w':>5} {'r':>6} {'engine s':>9}")
    for _ in range(args.initial):
        u = torch.rand(len(names), generator=g, dtype=torch.float64)
        x = problem.as_dict((bounds[0] + u * (bounds[1] - bounds[0])).tolist())
        engine.observe(x, measure(x))
        print(f"{'init':>4} {engine.evaluations[-1][1]:8.4f} {engine.state.best_y:8.4f}")
    started = time.perf_counter()
    for step in range(1, args.steps + 1):
        t0 = time.perf_counter()
        x = engine.suggest()
        compute = time.perf_counter() - t0
        engine.observe(x, measure(x))
        s = engine.state
        r = f"{s.prior_r:6.2f}" if s.prior_r is not None else f"{'-':>6}"
        print(f"{step:>4} {engine.evaluations[-1][1]:8.4f} {s.best_y:8.4f} {s.prior_w:5.2f} {r} {compute:9.3f}")
    s = engine.state
    assert s.best_x is not None  # after the initial points
    print(f"best f = {s.best_y:.4f} mm after {args.steps} steps ({time.perf_counter() - started:.1f} s) at:")
    for name, value in s.best_x.items():
        print(f"  {name:24s} {value: .5f} {units[name]}")
    return 0
