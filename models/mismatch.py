"""The difference between the model a prior was trained on and the "machine" it meets.

At LCLS the surrogate trained on simulation met a machine whose magnets, cavities and screens were
offset and scaled from the simulated ones, and which drifted during a shift. ``MismatchedModel``
reproduces that around any :class:`~models.base.MachineModel`::

    x_model = input_scale * x + input_offset + input_drift * t
    y       = output_scale * model(x_model) + output_offset + output_drift * t

with ``t`` the time the mismatch has been advanced by (seconds). It is a plain torch module, a
MachineModel like the one it wraps: the simulated machine (``service.machine.sim.SimMachine``) puts it
between its magnets and the model, in-process and behind the simulated IOC.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
import yaml
from pydantic import BaseModel, ConfigDict, field_validator

from models.base import MachineModel


class Mismatch(BaseModel):
    """Per-channel offsets, scales and drift rates, keyed by input or output name. Missing names: none."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    input_offset: dict[str, float] = {}
    input_scale: dict[str, float] = {}
    input_drift: dict[str, float] = {}  # input units per second
    output_offset: dict[str, float] = {}
    output_scale: dict[str, float] = {}
    output_drift: dict[str, float] = {}  # output units per second

    @field_validator("*")
    @classmethod
    def _finite(cls, values: dict[str, float]) -> dict[str, float]:
        bad = {k: v for k, v in values.items() if not math.isfinite(v)}
        if bad:
            raise ValueError(f"values must be finite, got {bad}")
        return values

    @field_validator("input_scale", "output_scale")
    @classmethod
    def _nonzero(cls, values: dict[str, float]) -> dict[str, float]:
        zero = [k for k, v in values.items() if v == 0]
        if zero:
            raise ValueError(f"a scale of 0 removes the channel: {zero}")
        return values

    @classmethod
    def from_yaml(cls, path: str | Path) -> Mismatch:
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of mismatch fields, got {type(data).__name__}")
        return cls.model_validate(data)

    @classmethod
    def load(cls, source: str | Path) -> Mismatch:
        """From a YAML file, or by the name of one the machine packages ship (`shipped_mismatches`):
        a wheel's users have no checkout to give a path into."""
        if Path(source).is_file():
            return cls.from_yaml(source)
        name, shipped = str(source), shipped_mismatches()
        if name in shipped:
            return cls.from_yaml(shipped[name])
        raise ValueError(f"mismatch {name!r}: no such file, nor a shipped mismatch ({', '.join(shipped)})")

    def check_names(self, input_names: Sequence[str], output_names: Sequence[str]) -> None:
        """Raise ValueError naming the field and the keys that the model does not have."""
        for field, known in [
            ("input_offset", input_names),
            ("input_scale", input_names),
            ("input_drift", input_names),
            ("output_offset", output_names),
            ("output_scale", output_names),
            ("output_drift", output_names),
        ]:
            unknown = sorted(set(getattr(self, field)) - set(known))
            if unknown:
                raise ValueError(f"mismatch.{field}: unknown channels {unknown}; the model has {list(known)}")


def shipped_mismatches() -> dict[str, Path]:
    """The mismatches shipped with the machine packages (``models/<machine>/mismatches/<name>.yaml``), by name."""
    return {p.stem: p for p in sorted(Path(__file__).parent.glob("*/mismatches/*.yaml"))}


def _vector(values: Mapping[str, float], names: Sequence[str], fill: float) -> torch.Tensor:
    return torch.tensor([values.get(n, fill) for n in names], dtype=torch.float64)


class MismatchedModel(MachineModel):
    """``model`` as the machine sees it under ``mismatch``. Same channels, so it drops in anywhere."""

    input_offset: torch.Tensor
    input_scale: torch.Tensor
    input_drift: torch.Tensor
    output_offset: torch.Tensor
    output_scale: torch.Tensor
    output_drift: torch.Tensor

    def __init__(self, model: MachineModel, mismatch: Mismatch):
        super().__init__(model.inputs, model.outputs)
        mismatch.check_names(model.input_names, model.output_names)
        self.model = model
        self.mismatch = mismatch
        ins, outs = model.input_names, model.output_names
        self.register_buffer("input_offset", _vector(mismatch.input_offset, ins, 0.0))
        self.register_buffer("input_scale", _vector(mismatch.input_scale, ins, 1.0))
        self.register_buffer("input_drift", _vector(mismatch.input_drift, ins, 0.0))
        self.register_buffer("output_offset", _vector(mismatch.output_offset, outs, 0.0))
        self.register_buffer("output_scale", _vector(mismatch.output_scale, outs, 1.0))
        self.register_buffer("output_drift", _vector(mismatch.output_drift, outs, 0.0))
        self.elapsed = 0.0  # seconds of drift so far

    @property
    def drifts(self) -> bool:
        """Whether the output depends on the time advanced."""
        return bool(self.input_drift.any() or self.output_drift.any())

    def advance(self, dt: float) -> None:
        """Let the machine drift for ``dt`` seconds."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite non-negative number of seconds, got {dt}")
        self.elapsed += dt

    def reset(self) -> None:
        self.elapsed = 0.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(torch.float64)
        x_model = self.input_scale * x + self.input_offset + self.input_drift * self.elapsed
        y = self.model(x_model)
        return self.output_scale * y + self.output_offset + self.output_drift * self.elapsed
