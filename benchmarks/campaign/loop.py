"""One benchmark run: BO with one arm's prior on the simulated machine, recorded step by step.

A campaign runs thousands of evaluations, so it drives the simulated machine (`SimMachine`, instant
magnets, the scenario's relative output noise from the run's own seed) directly instead of through the
daemon's guard and settling: what the benchmark compares is the optimizer. Every arm of a run sees the
same noise sequence (common random numbers).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from benchmarks.campaign.spec import Arm, Scenario, World, run_seed
from benchmarks.campaign.stats import best_seen
from models.base import MachineModel
from service.expression import Expression
from service.machine import SimMachine, SimSettings


@dataclass(frozen=True)
class Sample:
    objective: float
    inputs: torch.Tensor  # [n_inputs] every model input, PV units
    outputs: torch.Tensor  # [n_outputs] as measured (noise included)


class Measure:
    """Set the variables on the simulated machine, read its outputs, make the objective.

    Inputs that are neither variables nor `constants` stay at the model's defaults.
    """

    def __init__(
        self, model: MachineModel, variable_names: Sequence[str], constants: Mapping[str, float],
        aliases: Mapping[str, str], expression: str, noise: float = 0.0, seed: int = 0,
    ):
        unknown = (set(variable_names) | set(constants)) - set(model.input_names)
        if unknown:
            raise KeyError(f"model has no inputs {sorted(unknown)}")
        self.machine = SimMachine(model, settings=SimSettings(output_noise=noise, seed=seed))
        self.machine.write(constants, "constants")
        self.expression = Expression(expression, aliases)
        self.aliases = dict(aliases)
        self.columns = [model.input_names.index(n) for n in variable_names]

    def __call__(self, setpoints: dict[str, float]) -> Sample:
        self.machine.write(setpoints, "benchmark")
        readings = self.machine.read(self.machine.model.output_names)
        outputs = torch.tensor([r.value for r in readings.values()], dtype=torch.float64)
        y = float(self.expression({a: readings[pv].value for a, pv in self.aliases.items()}))
        return Sample(y, torch.from_numpy(self.machine.setpoints.copy()), outputs)


def _calibrated_prior(world: World, base: Any, history: list[Sample]) -> Any:
    """Refit offset/scale calibration layers of the nominal model on this run's own measurements."""
    from models.calibration import refit

    fit = dict(world.calibration["fit"])
    names = fit.pop("output_names", None) or base.output_names
    x = torch.stack([m.inputs for m in history])
    y = torch.stack([m.outputs for m in history])[:, [world.machine.output_names.index(n) for n in names]]
    calibrated, _ = refit(base, x, y, names, **world.calibration["terms"], **fit)
    return world.objective_prior(calibrated)


def run_one(scenario: Scenario, world: World, arm: Arm, run: int, steps: int, base_seed: int = 0) -> dict[str, Any]:
    """Initial points, then ``steps`` suggest → measure → observe cycles.

    Everything random in a run (initial points, measurement noise, the engine's own seed) comes from
    the run seed, which does not depend on the arm.
    """
    from service.engine import Engine, EngineSettings
    from service.engine.likelihood import LENGTHSCALES, NOISE

    torch.set_num_threads(1)  # one core per worker; the cluster provides the parallelism
    seed = run_seed(scenario.name, run, base_seed)
    measure = Measure(world.machine, world.variable_names, world.constants, world.aliases, world.expression,
                      noise=scenario.noise, seed=seed)
    base_prior = arm.prior_model(world)
    engine = Engine(
        world.problem,
        prior=None if base_prior is None else world.objective_prior(base_prior),
        weight=dict(arm.weight),
        acquisition=dict(scenario.acquisition),
        seed=seed,
        settings=EngineSettings(**arm.settings),
    )
    names = world.variable_names
    history: list[Sample] = []
    trace: dict[str, list] = {k: [] for k in ("prior_r", "prior_mae", "prior_w", "suggest_s", "fit_s", "acq_s",
                                              "fit_ok", "noise", "lengthscales")}
    started = time.perf_counter()

    for x0 in world.initial_points(seed):
        setpoints = dict(zip(names, x0.tolist()))
        history.append(measure(setpoints))
        engine.observe(setpoints, history[-1].objective)
    n_initial = len(history)

    for step in range(1, steps + 1):
        if arm.recalibrate_every and step > 1 and (step - 1) % arm.recalibrate_every == 0:
            engine.set_prior(_calibrated_prior(world, base_prior, history))
        t0 = time.perf_counter()
        setpoints = engine.suggest()
        trace["suggest_s"].append(time.perf_counter() - t0)
        engine.fit_ahead()  # what the daemon's engine worker does while the machine measures
        history.append(measure(setpoints))
        engine.observe(setpoints, history[-1].objective)
        state = engine.state
        for key in ("prior_r", "prior_mae", "prior_w", "fit_s", "acq_s", "fit_ok"):
            trace[key].append(getattr(state, key))
        fitted = engine.hyperparameters or {}  # raw values are the values (the engine's GP: no transforms)
        trace["noise"].append(float(fitted[NOISE]) if NOISE in fitted else None)
        trace["lengthscales"].append(fitted[LENGTHSCALES].flatten().tolist() if LENGTHSCALES in fitted else None)

    ys = [m.objective for m in history]
    # best-seen at step k: over the initial points and the first k BO steps (step 0: initial points only)
    best = best_seen(ys, scenario.maximize)[n_initial - 1:]
    return {
        "arm": arm.label,
        "run": run,
        "seed": seed,
        "n_initial": n_initial,
        "y": ys,
        "best": best,
        "x": [m.inputs[measure.columns].tolist() for m in history],
        "wall_s": time.perf_counter() - started,
        **trace,
    }
