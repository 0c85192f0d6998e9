"""The injector simulator's free physical parameters, fitted jointly to the published surrogate's landscape.

The public facts about the LCLS injector fix the lattice, the channels and their units, but not some
of the physics that shapes the landscape: SOL1's field profile, the gun's energy and launch phase, the
cathode's MTE, where the laser's Gaussian is cut, and the narrowest vacuum pipe along the drifts.
Varied one at a time, none of them brings the simulator to the figures the landscape study holds it
to (benchmarks/results/injector-landscape); varied together within their physical ranges, they do.

``fit`` searches those ranges: a scrambled Sobol design on few samples per box, then Nelder–Mead from
the design's best on more. Its score is the misfit of those figures (defaults within 20 %, medians and
95th percentiles within 30 %), aimed at 80 % of each band, with a small pull towards the reference
values themselves. The defaults of ``Lattice`` and ``Gun`` are its result (``python -m
benchmarks.injector_fit`` reruns it: benchmarks/results/injector-fit).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import torch
from tqdm.auto import tqdm

from models.injector.landscape import BOXES, REFERENCE, REFERENCE_DEFAULT_SIZES_UM, landscape
from models.injector.simulator import Gun, InjectorSimulator, Lattice


@dataclass(frozen=True)
class Parameter:
    """One physical parameter: where it lives (``Lattice`` or ``Gun`` field), its range and the range's reason."""

    name: str
    part: str
    low: float
    high: float
    why: str


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("solenoid_flat", "lattice", 0.0, 0.4, "SOL1's flat share: cos² ends only, to past the 0.3 the IMPACT-T "
              "envelope asks"),
    Parameter("crest_energy_mev", "gun", 5.5, 6.5, "the LCLS gun's 6 MeV, ± 0.5"),
    Parameter("launch_phase_deg", "gun", 20.0, 45.0, "around the 30° operating phase, short of the crest (48°)"),
    Parameter("mte_ev", "gun", 0.25, 0.9, "copper cathodes' measured thermal emittance, about 0.7–1.3 µm per mm rms"),
    Parameter("laser_cutoff_sigmas", "gun", 1.0, 2.5, "the laser's Gaussian cut from a flat-ish disk to nearly uncut"),
    Parameter("beam_pipe_radius", "lattice", 0.010, 0.040, "the narrowest pipe along the drifts: 10 mm (below "
              "the 11.6 mm irises) to wider than any bore"),
)

Targets = Mapping[str, tuple[float, float]]  # figure → (reference, relative tolerance)

DEFAULT_TOLERANCE, QUANTILE_TOLERANCE = 0.2, 0.3
TARGETS: dict[str, tuple[float, float]] = {
    "sigma_x_um": (REFERENCE_DEFAULT_SIZES_UM[0], DEFAULT_TOLERANCE),
    "sigma_y_um": (REFERENCE_DEFAULT_SIZES_UM[1], DEFAULT_TOLERANCE),
    **{f"{key}_{box}": (REFERENCE[box][key], QUANTILE_TOLERANCE) for box in BOXES for key in ("median", "95%")},
}
# The reference's εn at the defaults, 0.5–0.6 µm (``--emittance`` of benchmarks.injector_fit): a sanity range the
# landscape fit misses (0.94 / 1.09 µm), largely through its MTE. With these targets the MTE is held near the
# reference's "about 0.4 eV" too (EMITTANCE_PARAMETERS).
EMITTANCE_TARGETS: dict[str, tuple[float, float]] = {
    **TARGETS, "emit_x_um": (0.55, DEFAULT_TOLERANCE), "emit_y_um": (0.55, DEFAULT_TOLERANCE)}
EMITTANCE_PARAMETERS: tuple[Parameter, ...] = tuple(
    replace(p, low=0.3, high=0.5, why="the reference's about 0.4 eV, ± 0.1") if p.name == "mte_ev" else p
    for p in PARAMETERS)
AIM = 0.8  # of each tolerance band
PULL = 0.01  # weight of the squared log ratio to each reference value


def simulator(values: Mapping[str, float]) -> InjectorSimulator:
    """The default simulator with ``values`` (parameter name → value) in its ``Lattice`` and ``Gun``."""
    unknown = set(values) - {p.name for p in PARAMETERS}
    if unknown:
        raise KeyError(f"unknown physics parameters {sorted(unknown)}; known: {[p.name for p in PARAMETERS]}")
    parts: dict[str, dict[str, Any]] = {
        part: {p.name: values[p.name] for p in PARAMETERS if p.part == part and p.name in values}
        for part in ("lattice", "gun")}
    return InjectorSimulator(lattice=replace(Lattice(), **parts["lattice"]), gun=replace(Gun(), **parts["gun"]))


def figures(sim: InjectorSimulator, samples: int, seed: int = 0) -> dict[str, float]:
    """The sizes (µm) and normalized emittances (µm) at the defaults, and each box's median and 95th
    percentile of f (mm): every figure of ``TARGETS`` and ``EMITTANCE_TARGETS``."""
    with torch.no_grad():
        y = sim(sim.defaults()[None])[0]
    emit = [float(y[list(sim.output_names).index(f"norm_emit_{axis}")]) * 1e6 for axis in "xy"]
    out = {"sigma_x_um": float(y[0]), "sigma_y_um": float(y[1]), "emit_x_um": emit[0], "emit_y_um": emit[1]}
    for box in BOXES:
        table = landscape(sim, box, n=samples, seed=seed)
        out[f"median_{box}"], out[f"95%_{box}"] = table["median"], table["95%"]
    return out


def misfit(values: Mapping[str, float], targets: Targets = TARGETS) -> float:
    """0 when every figure of ``targets`` lies within ``AIM`` of its band, but for the small pull to the references."""
    total = 0.0
    for key, (reference, tolerance) in targets.items():
        if not math.isfinite(values[key]) or values[key] <= 0:
            return math.inf
        error = abs(math.log(values[key] / reference))
        total += max(0.0, error - AIM * math.log(1 + tolerance)) ** 2 + PULL * error**2
    return total


def within(values: Mapping[str, float], targets: Targets = TARGETS) -> dict[str, bool]:
    """Whether each figure of ``targets`` lies within its tolerance of the reference."""
    return {key: abs(values[key] / reference - 1) <= tolerance for key, (reference, tolerance) in targets.items()}


@dataclass(frozen=True)
class Trial:
    """One simulator tried: its parameter values, its figures (empty if it could not be tracked), its misfit."""

    values: dict[str, float]
    figures: dict[str, float]
    misfit: float


def _evaluate(args: tuple[dict[str, float], int, int, Targets]) -> Trial:
    values, samples, seed, targets = args
    torch.set_num_threads(1)  # one thread per pool worker: the workers share the cores
    try:
        fig = figures(simulator(values), samples, seed)
    except (FloatingPointError, ValueError):  # a setting the simulator cannot track scores as the worst
        return Trial(values, {}, math.inf)
    return Trial(values, fig, misfit(fig, targets))


def _point(u: torch.Tensor, parameters: tuple[Parameter, ...]) -> dict[str, float]:
    """Parameter values at unit-cube coordinates ``u`` (clipped into the cube)."""
    return {p.name: p.low + (p.high - p.low) * min(max(float(c), 0.0), 1.0) for p, c in zip(parameters, u)}


@dataclass(frozen=True)
class FitResult:
    """Every trial of the design and of the refinement, in the order they ran."""

    design: list[Trial]
    refinement: list[Trial]

    @property
    def best(self) -> Trial:
        """The refinement's best (measured on more samples than the design), or the design's without one."""
        return min(self.refinement or self.design, key=lambda t: t.misfit)


def fit(designs: int = 400, design_samples: int = 300, evaluations: int = 150, samples: int = 600, seed: int = 1,
        workers: int = 2, progress: bool = True, parameters: tuple[Parameter, ...] = PARAMETERS,
        targets: Targets = TARGETS) -> FitResult:
    """Sobol design (``designs`` points, ``design_samples`` per box), then Nelder–Mead (``evaluations``, at
    ``samples`` per box) from the design's best; every landscape on the same uniform samples (seed 0).
    ``parameters`` and ``targets``: the landscape fit's by default, EMITTANCE_PARAMETERS and _TARGETS with εn."""
    from scipy.optimize import minimize

    cube = torch.quasirandom.SobolEngine(len(parameters), scramble=True, seed=seed).draw(designs).double()
    jobs = [(_point(u, parameters), design_samples, 0, targets) for u in cube]
    with ProcessPoolExecutor(workers) as pool:
        design = list(tqdm(pool.map(_evaluate, jobs), total=designs, desc="design", unit="model", disable=not progress))
    start = min(design, key=lambda t: t.misfit)
    refinement: list[Trial] = []
    bar = tqdm(total=evaluations, desc="Nelder–Mead", unit="model", disable=not progress)

    def score(u: Any) -> float:
        trial = _evaluate((_point(torch.as_tensor(u), parameters), samples, 0, targets))
        refinement.append(trial)
        bar.update()
        return trial.misfit

    lows = torch.tensor([p.low for p in parameters], dtype=torch.float64)
    spans = torch.tensor([p.high - p.low for p in parameters], dtype=torch.float64)
    u0 = (torch.tensor([start.values[p.name] for p in parameters], dtype=torch.float64) - lows) / spans
    minimize(score, u0.numpy(), method="Nelder-Mead", options={"maxfev": evaluations, "xatol": 1e-3, "fatol": 1e-4})
    bar.close()
    return FitResult(design, refinement)

