"""A two-input, two-output linear MachineModel whose outputs the tests can predict by hand."""

from __future__ import annotations

import torch

from models.base import Channel, MachineModel


class Linear(MachineModel):
    """y0 = a + 2b, y1 = 3a."""

    def __init__(self):
        super().__init__(
            [Channel(name="a", unit="", low=-10, high=10, default=1), Channel(name="b", unit="", low=-10, high=10, default=2)],
            [Channel(name="y0", unit="", low=-100, high=100, default=0), Channel(name="y1", unit="", low=-100, high=100, default=0)],
        )

    def forward(self, x):
        return torch.stack([x[..., 0] + 2 * x[..., 1], 3 * x[..., 0]], dim=-1)
