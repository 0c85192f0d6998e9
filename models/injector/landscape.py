"""The injector's landscape: how the paper's objective f is distributed over uniform random settings.

The published surrogate's documented figures (20,000 uniform samples per box)
describe a realistic LCLS injector; ``landscape`` measures the same quantiles on any injector model, so
a simulator can be held to them. The three boxes are the paper's 9-variable experiment ranges, the
13 free variables' full channel ranges with the laser at its defaults (11), and the paper's 13-variable
ranges; inputs not in a box stay at their defaults.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from models.base import MachineModel
from models.injector.channels import (
    INJECTOR_INPUTS,
    NINE_D_RANGES,
    SIMULATION_STUDY_RANGES,
    THIRTEEN_D_RANGES,
    objective_mm,
)
from models.training.data import simulate

_CHANNEL_RANGES = {c.name: (c.low, c.high) for c in INJECTOR_INPUTS}

BOXES: dict[int, dict[str, tuple[float, float]]] = {
    9: dict(NINE_D_RANGES),
    11: {name: _CHANNEL_RANGES[name] for name in SIMULATION_STUDY_RANGES},  # its variables, their full ranges
    13: dict(THIRTEEN_D_RANGES),
}

QUANTILES: dict[str, float] = {"min": 0.0, "5%": 0.05, "25%": 0.25, "median": 0.5, "75%": 0.75, "95%": 0.95, "max": 1.0}

# The published surrogate's table, f in mm (reference "The published surrogate's landscape").
REFERENCE: dict[int, dict[str, float]] = {
    9: {"min": 0.115, "5%": 0.475, "25%": 1.14, "median": 2.13, "75%": 3.55, "95%": 5.97, "max": 9.33},
    11: {"min": 0.096, "5%": 0.75, "25%": 2.07, "median": 3.76, "75%": 6.28, "95%": 10.3, "max": 19.9},
    13: {"min": 0.111, "5%": 0.76, "25%": 2.02, "median": 3.63, "75%": 5.84, "95%": 9.47, "max": 18.4},
}
REFERENCE_DEFAULT_SIZES_UM = (305.0, 124.0)


def box_inputs(box: int | Mapping[str, tuple[float, float]], n: int, seed: int) -> torch.Tensor:
    """``n`` uniform settings over ``box`` (a key of BOXES or name → range), the other inputs at defaults."""
    ranges = BOXES[box] if isinstance(box, int) else box
    names = [c.name for c in INJECTOR_INPUTS]
    unknown = set(ranges) - set(names)
    if unknown:
        raise KeyError(f"box names unknown injector inputs {sorted(unknown)}")
    x = torch.tensor([c.default for c in INJECTOR_INPUTS], dtype=torch.float64).repeat(n, 1)
    u = torch.rand(n, len(ranges), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    for j, (name, (lo, hi)) in enumerate(ranges.items()):
        x[:, names.index(name)] = lo + (hi - lo) * u[:, j]
    return x


def landscape(model: MachineModel, box: int | Mapping[str, tuple[float, float]], n: int = 20_000,
              seed: int = 0) -> dict[str, float]:
    """Quantiles of f (mm) over ``n`` uniform settings of ``box``, and the share of samples whose two sizes
    both lie within 0.05–5 mm (``in_range``)."""
    y = simulate(model, box_inputs(box, n, seed), progress=False)
    f = objective_mm(y)
    table = {key: float(torch.quantile(f, q)) for key, q in QUANTILES.items()}
    table["in_range"] = float(((y[:, :2] > 50) & (y[:, :2] < 5000)).all(-1).double().mean())
    return table


def best_of_box(model: MachineModel, box: int | Mapping[str, tuple[float, float]], starts: int = 64,
                steps: int = 100, seed: int = 0, lr: float = 0.1) -> dict[str, Any]:
    """The lowest f (mm) found by Adam from ``starts`` uniform starts inside ``box`` (the model is
    differentiable), with the sizes (µm) and the free inputs there; a sigmoid keeps each in its range."""
    ranges = BOXES[box] if isinstance(box, int) else box
    names = [c.name for c in INJECTOR_INPUTS]
    idx = [names.index(n) for n in ranges]
    lo = torch.tensor([r[0] for r in ranges.values()], dtype=torch.float64)
    hi = torch.tensor([r[1] for r in ranges.values()], dtype=torch.float64)
    u0 = torch.rand(starts, len(idx), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    u = torch.logit(u0.clamp(0.02, 0.98)).requires_grad_(True)
    opt = torch.optim.Adam([u], lr=lr)
    base = torch.tensor([c.default for c in INJECTOR_INPUTS], dtype=torch.float64)
    for _ in range(steps):
        x = base.repeat(starts, 1)
        x[:, idx] = lo + (hi - lo) * torch.sigmoid(u)
        f = objective_mm(model(x))
        opt.zero_grad()
        f.sum().backward()
        opt.step()
    with torch.no_grad():
        x = base.repeat(starts, 1)
        x[:, idx] = lo + (hi - lo) * torch.sigmoid(u)
        y = model(x)
        f = objective_mm(y)
    i = int(f.argmin())
    out: dict[str, Any] = {"f": float(f[i]), "sigma_x_um": float(y[i, 0]), "sigma_y_um": float(y[i, 1])}
    return {**out,
            "inputs": dict(zip(ranges, x[i, idx].tolist()))}
