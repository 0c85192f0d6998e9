"""A two-input analytic machine: the physicists' guide's "Adding a machine", followed for a test."""

from __future__ import annotations

from pathlib import Path

import torch

from models.base import Channel, MachineModel

CENTRE = (0.3, -0.2)  # kG: where the spot is smallest
INPUTS = (
    Channel(name="PARA:Q1:BCTRL", unit="kG", low=-1.0, high=1.0, default=-0.8, description="first quad"),
    Channel(name="PARA:Q2:BCTRL", unit="kG", low=-1.0, high=1.0, default=0.7, description="second quad"),
)
OUTPUTS = (Channel(name="PARA:SPOT", unit="mm", low=0.0, high=10.0, default=1.0, description="spot size"),)


class Parabola(MachineModel):
    """spot = 0.1 + (q1 − 0.3)² + (q2 + 0.2)², in mm."""

    def __init__(self) -> None:
        super().__init__(INPUTS, OUTPUTS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        centre = torch.tensor(CENTRE, dtype=torch.float64)
        return (0.1 + ((x.to(torch.float64) - centre) ** 2).sum(-1)).unsqueeze(-1)


def train(out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
    """A small surrogate of the parabola, saved as `parabola` under `out` (the registry's trainer)."""
    from models.io import save_model
    from models.metrics import pearson
    from models.nn import MLPSpec
    from models.surrogate import SurrogateModel
    from models.training.data import simulate, sobol_inputs, uniform_inputs
    from models.training.fit import FitConfig, fit

    simulator = Parabola()
    x = sobol_inputs(INPUTS, 256 if quick else 2048, seed)
    y = simulate(simulator, x, progress=progress)
    torch.manual_seed(seed)
    spec = MLPSpec(n_inputs=2, n_outputs=1, hidden=(16, 16), activation="tanh")
    model = SurrogateModel(INPUTS, OUTPUTS, spec, torch.zeros(2), torch.ones(2), torch.zeros(1), torch.ones(1))
    fit(model, x, y, FitConfig(epochs=20 if quick else 200, batch_size=64, lr=1e-2, seed=seed), progress=progress)
    x_test = uniform_inputs(INPUTS, 500, seed + 1)
    with torch.no_grad():
        r = pearson(model(x_test), simulator(x_test))
    path = save_model(model, Path(out) / "parabola", metadata={"r_held_out": r})
    return f"parabola surrogate: r = {r:.3f} on 500 held-out points → {path}"
