"""Another lab's model, made with lume-torch's own API and nothing of Heron's, unlike Heron's models in
every way a model file may differ: float32, botorch AffineInputTransform transformers pickled beside it
(lume-torch's `dump`), an output with no range and no default, a read-only input, other names and units.

Two quads (A) in front of a screen whose beam size (mm) is a bowl with its minimum at Q1 = 1, Q2 = -0.5,
learned by a small tanh network in a few hundred seeded Adam steps; the gun energy (MeV) is read-only.
"""

from __future__ import annotations

from pathlib import Path

import torch
from botorch.models.transforms.input import AffineInputTransform
from lume_torch.models import TorchModel
from lume_torch.variables import TorchScalarVariable

Q1, Q2, GUN, SIGMA, X = "LAB:Q1:I", "LAB:Q2:I", "LAB:GUN:E", "LAB:SCR:SIGMA", "LAB:SCR:X"
BEST = {Q1: 1.0, Q2: -0.5}


def _bowl(x: torch.Tensor) -> torch.Tensor:
    """Beam size (mm) and centroid (mm) of quads x[:, 0], x[:, 1] and gun energy x[:, 2]."""
    sigma = 0.5 + 0.4 * (x[:, 0] - BEST[Q1]) ** 2 + 0.25 * (x[:, 1] - BEST[Q2]) ** 2 + 0.1 * (x[:, 2] - 5.0)
    return torch.stack([sigma, 0.8 * x[:, 0] - 0.3 * x[:, 1]], dim=-1)


def make_lab_model(directory: Path, seed: int = 0) -> tuple[TorchModel, Path]:
    """Train and `dump` the lab's model into `directory`; returns it and the YAML's path."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    x = torch.rand(512, 3, generator=g) * torch.tensor([6.0, 6.0, 2.0]) + torch.tensor([-3.0, -3.0, 4.0])
    y = _bowl(x)
    x_in = AffineInputTransform(3, coefficient=torch.tensor([3.0, 3.0, 1.0]), offset=torch.tensor([0.0, 0.0, 5.0]))
    y_out = AffineInputTransform(2, coefficient=y.std(0), offset=y.mean(0))
    net = torch.nn.Sequential(torch.nn.Linear(3, 24), torch.nn.Tanh(), torch.nn.Linear(24, 2))
    optimizer = torch.optim.Adam(net.parameters(), lr=0.02)
    z, t = x_in.transform(x), (y - y.mean(0)) / y.std(0)
    for _ in range(600):
        optimizer.zero_grad()
        loss = ((net(z) - t) ** 2).mean()
        loss.backward()
        optimizer.step()
    model = TorchModel(
        model=net,
        input_variables=[
            TorchScalarVariable(name=Q1, value_range=(-3.0, 3.0), default_value=-2.0, unit="A"),
            TorchScalarVariable(name=Q2, value_range=(-3.0, 3.0), default_value=2.0, unit="A"),
            TorchScalarVariable(name=GUN, value_range=(4.0, 6.0), default_value=5.0, unit="MeV", read_only=True),
        ],
        output_variables=[
            TorchScalarVariable(name=SIGMA, unit="mm"),
            TorchScalarVariable(name=X, value_range=(-20.0, 20.0), default_value=0.0, unit="mm"),
        ],
        input_transformers=[x_in],
        output_transformers=[y_out],
        precision="single",
    )
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "model_config.yaml"
    model.dump(str(path))
    return model, path
