"""The paper's figures as scenarios: injector (simulation study, recovery, 9-D sim-to-machine), AMIS, fel73.

Choices that the paper leaves open are made here and recorded in each world's ``notes`` (and so in
the results JSON):

- Ground truth of the simulation studies is the shipped ``injector`` surrogate, as in the paper
  ("the original model is used to represent the objective function"). Its graded variants (poor, fair,
  good) are priors of graded accuracy with respect to it, and the ideal prior is the truth model itself.
- Runs start from 3 uniform random points drawn from the run seed (the same for every prior),
  as the paper's 73-D study does; the sim-to-machine runs start from 3 points fixed for all runs,
  as the LCLS experiment did.
- The sim-to-machine "machine" is the nominal surrogate behind a documented mismatch
  (models/injector/mismatches, one file per regime), measured with 2 % relative noise on the beam sizes.
- AMIS runs start from one fixed point whose 16O transmission is below 5 %, as at ATLAS.
- fel73 (the 73-D study): the machine is the Cheetah tracking with per-quad calibration errors
  (models.fel73.mismatch, 3 % rms, seed 73), measured with 5 % relative noise (SASE fluctuations);
  every prior was made from the nominal lattice (the NN surrogates, the tracking itself), so none is
  the truth. Runs start from 3 uniform random settings of the run seed, with the whole box open to
  each step (no max_travel), as in the paper.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import torch

from benchmarks.campaign.spec import Arm, Scenario, World
from models.metrics import pearson
from service.config import PriorConfig

GRADES = ("poor", "fair", "good")  # injector_<grade>: the paper's r −0.13 / 0.35 / 0.69 (models/injector/training.py)


def lcls_objective() -> tuple[str, dict[str, str]]:
    """The paper's f in mm (the model's beam sizes are in µm)."""
    from models.injector.channels import LCLS_OBJECTIVE, LCLS_OBJECTIVE_ALIASES, OBJECTIVE_UM_TO_MM

    return f"({LCLS_OBJECTIVE}) * {OBJECTIVE_UM_TO_MM}", dict(LCLS_OBJECTIVE_ALIASES)


def _problem(model, ranges: Mapping[str, tuple[float, float]], direction: str):
    """Free variables: the ranged inputs with low < high. Pinned ones become constants.
    Returns the problem, the constants and the free variables' bounds ``[2, d]``."""
    from service.engine import Objective, Problem, Variable

    units = {c.name: c.unit for c in model.inputs}
    free = {n: r for n, r in ranges.items() if r[0] < r[1]}
    constants = {n: r[0] for n, r in ranges.items() if r[0] == r[1]}
    variables = [Variable(name=n, unit=units[n], low=lo, high=hi) for n, (lo, hi) in free.items()]
    bounds = torch.tensor(list(zip(*free.values())), dtype=torch.float64)
    return Problem(variables=variables, objective=Objective(name="f", direction=direction)), constants, bounds


def _uniform(bounds: torch.Tensor, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return bounds[0] + (bounds[1] - bounds[0]) * torch.rand(n, bounds.shape[1], generator=g, dtype=torch.float64)


@functools.cache
def _shipped(name: str):
    from models.io import load_shipped

    return load_shipped(name).eval()


def _injector_prior(name: str):
    return _shipped("injector") if name == "ideal" else _shipped(name)


def _simulation_study() -> World:
    from models.injector.channels import THIRTEEN_D_RANGES

    truth = _shipped("injector")
    problem, constants, bounds = _problem(truth, THIRTEEN_D_RANGES, "minimize")
    expression, aliases = lcls_objective()
    world = World(problem, truth, constants, aliases, expression, _injector_prior,
                  initial_points=lambda seed: _uniform(bounds, 3, seed))
    world.notes.update(truth="shipped surrogate 'injector'", ideal_prior="the truth model itself",
                       free="the 13 ranged inputs of the paper's table 'LCLS Simulation Parameter Ranges' "
                            "(laser spot size and pulse length among them)",
                       fixed="charge and both cavity amplitudes at the model defaults",
                       departure="the paper's text fixes the laser spot size and pulse length and frees the "
                                 "amplitudes; its range table, followed here, does the opposite",
                       initial="3 uniform random points per run seed", free_variables=len(problem.variables))
    return world


def _worst_prior_name(world: World) -> str:
    """The least correlated graded variant on a fixed random sample: the recovery study's prior."""
    x = _uniform(world.bounds(), 1000, seed=99)
    with torch.no_grad():
        y = world.objective_prior(world.machine)(x)
        r = {f"injector_{g}": pearson(world.objective_prior(_shipped(f"injector_{g}"))(x), y) for g in GRADES}
    world.notes["recovery_candidates_r"] = r
    return min(r, key=lambda name: r[name] or 0.0)  # an undefined r counts as none


def _recovery() -> World:
    world = _simulation_study()
    worst = _worst_prior_name(world)
    world.notes["worst_prior"] = worst
    world.load_prior = lambda name: _injector_prior(worst if name == "worst" else name)
    return world


def lcls_mismatch(regime: str = "mild"):
    """The documented sim-to-machine mismatches (models/injector/mismatches, benchmarks/results/README.md).

    mild: offsets, scales and screen scales that keep the nominal prior well correlated (r ≈ 0.9 on
    random points). experiment: every tuned magnet offset (the machine's optimum moves) and the OTR2
    screen reading 0.9 of the sizes; with that regime's fixed initial points (`FIXED_START_SEEDS`) the
    prior's r and MAE in the runs come near the paper's experiment, r = 0.29 ± 0.06 and MAE 0.25 ± 0.01 mm.
    """
    from models.mismatch import Mismatch, shipped_mismatches

    if regime not in FIXED_START_SEEDS:
        raise ValueError(f"regime {regime!r}: one of {sorted(FIXED_START_SEEDS)}")
    return Mismatch.from_yaml(shipped_mismatches()[f"lcls_{regime}"])


# The seed of each regime's 3 initial points, fixed for every run. The experiment's offsets (0.75 of an
# earlier draw's) and its seed were chosen on probe runs outside the campaign's (results README); the
# seed again after the surrogate's retraining on the fitted landscape, and the screen's scale after that.
FIXED_START_SEEDS = {"mild": 2024, "experiment": 185}


def _sim_to_machine(regime: str = "mild") -> World:
    from models.injector.channels import NINE_D_RANGES
    from models.mismatch import MismatchedModel

    nominal = _shipped("injector")
    mismatch = lcls_mismatch(regime)
    machine = MismatchedModel(nominal, mismatch).eval()
    problem, constants, bounds = _problem(nominal, NINE_D_RANGES, "minimize")
    expression, aliases = lcls_objective()
    start_seed = FIXED_START_SEEDS[regime]
    fixed = _uniform(bounds, 3, seed=start_seed)  # the same three points for every run
    world = World(problem, machine, constants, aliases, expression, _shipped, initial_points=lambda seed: fixed)
    # what an operator would recalibrate from beam sizes alone: an offset per tuned magnet and the
    # screens' scales, pulled towards identity because a run has few points
    world.calibration = {"terms": {"input_offsets": list(NINE_D_RANGES), "input_scales": [],
                                   "output_scales": list(aliases.values())},
                         "fit": {"output_names": list(aliases.values()), "loss": "log", "l2": 1e-2}}
    world.notes.update(truth=f"MismatchedModel(shipped 'injector', lcls_mismatch({regime!r}))",
                       calibration=world.calibration,
                       mismatch=mismatch.model_dump(), prior="shipped 'injector' (nominal)",
                       initial=f"3 fixed uniform random points (seed {start_seed}), the same for every run")
    return world


def _amis() -> World:
    from models.amis import AmisSimulator
    from service.engine import ObjectivePrior

    machine = AmisSimulator("16O").eval()
    ranges = {c.name: (c.low, c.high) for c in machine.inputs}
    problem, constants, bounds = _problem(machine, ranges, "maximize")
    # one fixed start near zero transmission, as at ATLAS: the first of a fixed random sample below 5 %
    candidates = _uniform(bounds, 2000, seed=7)
    with torch.no_grad():
        t = ObjectivePrior(machine, list(ranges), constants, {"T": "transmission"}, "T")(candidates)
    start = candidates[torch.nonzero(t < 0.05)[0, 0]].unsqueeze(0)
    world = World(problem, machine, constants, {"T": "transmission"}, "T", _shipped,
                  initial_points=lambda seed: start)
    world.notes.update(truth='AmisSimulator("16O")', prior_training="14N (shipped amis_14N*)",
                       initial={"point": start[0].tolist(), "transmission": float(t[t < 0.05][0])})
    return world


FEL73_NOISE = 0.05  # relative rms of each measurement: a SASE pulse energy fluctuates by several %
FEL73_L2 = 1.0  # recalibration pull: measured on 8 and 23 points, 1.0 and 0.1 gave the same optima (README)
FEL73_VARIANTS = (1000, 30_000, 100_000)  # the shipped fel73_samples_N (models.fel73.training)


@functools.cache
def _fel73_nominal():
    from models.fel73 import Fel73Simulator

    return Fel73Simulator().eval()


def _fel73_prior(name: str):
    """``sim``: the nominal tracking itself (the Cheetah prior); else a shipped fel73 surrogate."""
    return _fel73_nominal() if name == "sim" else _shipped(name)


def _fel73() -> World:
    """The fel73 study on the miscalibrated machine (per-quad calibration errors): Heron's extension."""
    from models.fel73.mismatch import SEED, SIGMA, calibration_errors
    from models.mismatch import MismatchedModel

    nominal = _fel73_nominal()
    machine = MismatchedModel(nominal, calibration_errors()).eval()
    world = _fel73_world(machine, f"MismatchedModel(Fel73Simulator(), calibration_errors(sigma={SIGMA}, seed={SEED}))")
    # what a run can recalibrate from pulse energies alone: a scale per quad (the error's own form),
    # fitted on log E (it spans ten decades), pulled towards no change since a run has few points
    ranges = [c.name for c in nominal.inputs]
    world.calibration = {"terms": {"input_offsets": [], "input_scales": ranges},
                         "fit": {"output_names": [world.aliases["E"]], "loss": "log", "l2": FEL73_L2, "steps": 50}}
    world.notes.update(calibration=world.calibration)
    return world


def _fel73_on_nominal() -> World:
    """The fel73 study as the paper ran it: the machine is the nominal tracking itself."""
    return _fel73_world(_fel73_nominal(), "Fel73Simulator() (the nominal tracking)")


def _fel73_world(machine: Any, truth: str) -> World:
    from models.fel73 import PULSE_ENERGY

    nominal = _fel73_nominal()
    ranges = {c.name: (c.low, c.high) for c in nominal.inputs}
    problem, constants, bounds = _problem(nominal, ranges, "maximize")
    world = World(problem, machine, constants, {"E": PULSE_ENERGY}, "E", _fel73_prior,
                  initial_points=lambda seed: _uniform(bounds, 3, seed))
    with torch.no_grad():
        on_machine = float(machine(nominal.defaults())[0])
    world.notes.update(truth=truth, priors="shipped fel73 surrogates and the nominal Fel73Simulator ('sim')",
                       design_on_machine_mJ=on_machine, design_on_nominal_mJ=float(nominal.outputs[0].default),
                       initial="3 uniform random points per run seed", noise=FEL73_NOISE,
                       free_variables=len(problem.variables))
    return world


_CONST = Arm("constant prior")
_CORR: Mapping[str, Any] = {"kind": "correlation", "w0": 0.2, "initial": 1.0}
_NO_STARTS: Mapping[str, Any] = {"prior_optimum_starts": False}
_LEARNED: Mapping[str, Any] = {"kind": "learned"}
# A run config's weight policy when it names none (chosen by the prior-study scenario)
DEFAULT_WEIGHT: Mapping[str, Any] = PriorConfig().weight.model_dump()


def _study_arms(
    grade: str, weights: tuple[str, ...] = ("w = 1", "correlation w0=0.2", "learned w", "learned w, never dropped")
) -> tuple[Arm, ...]:
    """One imperfect prior under each candidate remedy: the weight (fixed, correlation-adaptive, learned
    with and without its drop at r <= 0) crossed with the prior-optimum starts."""
    policies: dict[str, Mapping[str, Any]] = {"w = 1": {"kind": "fixed", "w": 1.0}, "correlation w0=0.2": _CORR,
                                              "learned w": _LEARNED,
                                              "learned w, never dropped": {**_LEARNED, "drop_at": None}}
    return tuple(Arm(f"NN {grade}, {w}{starts_label}", f"injector_{grade}", policies[w], settings=settings)
                 for w in weights for starts_label, settings in (("", {}), (", no starts", _NO_STARTS)))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "imperfect-priors", "LCLS injector surrogate, 13 free, EI: priors of graded accuracy",
            "Fig. 'LCLS BO with imperfect models'",
            (_CONST, *(Arm(f"NN {g}", f"injector_{g}", DEFAULT_WEIGHT) for g in GRADES),
             Arm("ideal prior", "ideal", DEFAULT_WEIGHT)),
            {"kind": "ei"}, False, "f = √(σx²+σy²) + |σx−σy| (mm)", 0.0, _simulation_study, 10, 30, log_y=True,
            # ordering by accuracy: each prior against every less accurate one
            comparisons=(("NN fair", "NN poor"), ("NN good", "NN fair"), ("NN good", "NN poor"),
                         ("ideal prior", "NN good")),
        ),
        Scenario(
            "prior-study",
            "Why an imperfect prior stalls: weight policies and prior-optimum starts (injector, 13 free, EI)",
            "Fig. 'LCLS BO with imperfect models' (causes)",
            (_CONST, *_study_arms("fair"), *_study_arms("poor"), *_study_arms("good", ("w = 1", "learned w"))),
            {"kind": "ei"}, False, "f = √(σx²+σy²) + |σx−σy| (mm)", 0.0, _simulation_study, 12, 30, log_y=True,
            # what the learned weight's drop at r <= 0 contributes
            comparisons=tuple((f"NN {g}, learned w", f"NN {g}, learned w, never dropped") for g in ("fair", "poor")),
        ),
        Scenario(
            "recovery", "Recovery from the least correlated prior (injector, 13 free, EI)",
            "Fig. 'LCLS BO recovery'",
            (_CONST, Arm("worst prior, raw", "worst"),
             Arm("worst prior, linear flattening N=10", "worst", {"kind": "linear", "n_steps": 10}),
             Arm("worst prior, correlation-adaptive w0=0.2", "worst", _CORR),
             Arm("worst prior, learned w (the default)", "worst", DEFAULT_WEIGHT),
             Arm("worst prior, raw, no prior-optimum starts", "worst", settings=_NO_STARTS)),
            {"kind": "ei"}, False, "f = √(σx²+σy²) + |σx−σy| (mm)", 0.0, _recovery, 10, 30, log_y=True,
            comparisons=(("worst prior, raw, no prior-optimum starts", "worst prior, raw"),),
        ),
        Scenario(
            "sim-to-machine", "9-D injector: nominal surrogate prior on a mismatched machine (EI)",
            "Fig. 'LCLS BO with NN prior' (experiment)",
            (_CONST, Arm("NN prior (nominal)", "injector"),
             Arm("NN prior, recalibrated every 5 steps", "injector", recalibrate_every=5),
             Arm("NN prior, learned w (the default)", "injector", DEFAULT_WEIGHT)),
            {"kind": "ei"}, False, "f = √(σx²+σy²) + |σx−σy| (mm)", 0.02, _sim_to_machine, 10, 20, log_y=True,
        ),
        Scenario(
            "sim-to-machine-experiment", "9-D injector: nominal prior, machine mismatched as in the experiment (EI)",
            "Fig. 'LCLS BO with NN prior' (experiment), in its regime: a poorly correlated prior",
            (_CONST, Arm("NN prior (nominal)", "injector"),
             Arm("NN prior, recalibrated every 5 steps", "injector", recalibrate_every=5),
             Arm("NN prior, correlation-adaptive w0=0.2", "injector", _CORR),
             Arm("NN prior, learned w (the default)", "injector", DEFAULT_WEIGHT)),
            {"kind": "ei"}, False, "f = √(σx²+σy²) + |σx−σy| (mm)", 0.02,
            functools.partial(_sim_to_machine, "experiment"), 10, 20, log_y=True,
        ),
        Scenario(
            "amis-transfer", "AMIS 16O machine, UCB β=2: priors trained on 14N",
            "Figs. 'ATLAS NN prior' and 'ATLAS corr'",
            (_CONST, Arm("14N prior", "amis_14N"),
             *(Arm(f"14N prior, {e} epoch{'' if e == 1 else 's'}", f"amis_14N_epochs_{e}") for e in (0, 1, 10, 100)),
             # the learned weight on the priors that stalled at w = 1 (AMIS's shipped config keeps w = 1)
             Arm("14N prior, learned w", "amis_14N", _LEARNED),
             *(Arm(f"14N prior, {e} epoch{'' if e == 1 else 's'}, learned w", f"amis_14N_epochs_{e}", _LEARNED)
               for e in (1, 10))),
            {"kind": "ucb", "beta": 2.0}, True, "transmission", 0.02, _amis, 10, 20,
        ),
        Scenario(
            "fel73", "fel73: FEL pulse energy, 73 quads, miscalibrated machine, EI: NN and Cheetah priors",
            "Fig. 'High-dimensional BO' (5a)",
            (_CONST, Arm("NN prior", "fel73"),
             *(Arm(f"NN prior, {n} samples", f"fel73_samples_{n}") for n in FEL73_VARIANTS),
             Arm("NN prior, no prior-optimum starts", "fel73", settings=_NO_STARTS),
             *(Arm(f"NN prior, {n} samples, no prior-optimum starts", f"fel73_samples_{n}", settings=_NO_STARTS)
               for n in FEL73_VARIANTS),
             Arm("Cheetah prior (nominal)", "sim"),
             Arm("Cheetah prior, recalibrated every 5 steps", "sim", recalibrate_every=5)),
            {"kind": "ei"}, True, "FEL pulse energy (mJ)", FEL73_NOISE, _fel73, 30, 50,
            comparisons=(("NN prior, no prior-optimum starts", "NN prior"),
                         *((f"NN prior, {n} samples, no prior-optimum starts", f"NN prior, {n} samples")
                           for n in FEL73_VARIANTS)),
        ),
        Scenario(
            "fel73-nominal", "fel73: FEL pulse energy, 73 quads, the nominal machine (as the paper), EI: NN prior",
            "Fig. 'High-dimensional BO' (5a)",
            (_CONST, Arm("NN prior", "fel73"), Arm("NN prior, no prior-optimum starts", "fel73", settings=_NO_STARTS)),
            {"kind": "ei"}, True, "FEL pulse energy (mJ)", FEL73_NOISE, _fel73_on_nominal, 30, 50,
            comparisons=(("NN prior, no prior-optimum starts", "NN prior"),),
        ),
    )
}

BO_SCENARIOS = tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown BO scenario {name!r}; choose from {', '.join(SCENARIOS)}") from None
