"""Small in-process machines for the machine-layer tests."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

from models.base import Channel, MachineModel
from service.machine import Machine, Reading
from service.naming import default_readback


class Bowl(MachineModel):
    """y = Σ (x_i − 1)², two free inputs and one fixed, outputs y and -y."""

    def __init__(self) -> None:
        super().__init__(
            inputs=[
                Channel(name="A:BCTRL", unit="kG", low=-2, high=2, default=0.0),
                Channel(name="B:BCTRL", unit="kG", low=-2, high=2, default=0.0),
                Channel(name="C:BCTRL", unit="kG", low=0.5, high=0.5, default=0.5),
            ],
            outputs=[
                Channel(name="Y", unit="", low=0, high=20, default=0),
                Channel(name="NEG", unit="", low=-20, high=0, default=0),
            ],
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = ((x[..., :2] - 1.0) ** 2).sum(-1)
        return torch.stack([y, -y], dim=-1)


class Recorder(Machine):
    """Remembers every write that reaches it, with the value it replaced; each setpoint's default
    readback reads what it was set to (a magnet that gets there at once)."""

    def __init__(self, values: Mapping[str, float]):
        self.values = dict(values)
        self.writes: list[tuple[str, float, float]] = []  # (pv, old, new)

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        setpoint_of = {default_readback(pv): pv for pv in self.values}
        return {n: Reading(self.values.get(setpoint_of.get(n, n), float("nan"))) for n in names}

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        for pv, v in setpoints.items():
            self.writes.append((pv, self.values[pv], v))
            self.values[pv] = v


class Scripted(Machine):
    """Plays a list of readings (one dict per read), then repeats the last."""

    def __init__(self, script: list[dict[str, Reading]]):
        self.script = script
        self.reads = 0

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        r = self.script[min(self.reads, len(self.script) - 1)]
        self.reads += 1
        return {n: r[n] for n in names}

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        raise AssertionError("not written in these tests")


class Linear(MachineModel):
    """y0 = a + 2b, y1 = 3a."""

    def __init__(self):
        super().__init__(
            [
                Channel(name="a", unit="", low=-10, high=10, default=1),
                Channel(name="b", unit="", low=-10, high=10, default=2),
            ],
            [
                Channel(name="y0", unit="", low=-100, high=100, default=0),
                Channel(name="y1", unit="", low=-100, high=100, default=0),
            ],
        )

    def forward(self, x):
        return torch.stack([x[..., 0] + 2 * x[..., 1], 3 * x[..., 0]], dim=-1)
