"""Training and test data drawn from a simulator over its input box, seeded so it regenerates exactly."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tqdm.auto import tqdm

from models.base import Channel, MachineModel


def input_box(
    channels: Sequence[Channel], ranges: Mapping[str, tuple[float, float]] | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Low and high corners: each channel's own range, or the one given in ``ranges`` by name."""
    ranges = ranges or {}
    unknown = set(ranges) - {c.name for c in channels}
    if unknown:
        raise KeyError(f"ranges name unknown channels {sorted(unknown)}")
    lo = torch.tensor([ranges.get(c.name, (c.low, c.high))[0] for c in channels], dtype=torch.float64)
    hi = torch.tensor([ranges.get(c.name, (c.low, c.high))[1] for c in channels], dtype=torch.float64)
    return lo, hi


def centred_scaling(channels: Sequence[Channel]) -> tuple[torch.Tensor, torch.Tensor]:
    """Offset and scale that map each channel's range onto [−1, 1], what a surrogate's network sees (a
    fixed channel, low == high: any non-zero scale, 1)."""
    lo, hi = input_box(channels)
    return (hi + lo) / 2, torch.where(hi > lo, (hi - lo) / 2, torch.ones_like(hi))


def sobol_inputs(channels: Sequence[Channel], n: int, seed: int,
                 ranges: Mapping[str, tuple[float, float]] | None = None) -> torch.Tensor:
    """A scrambled Sobol sequence over the box: space-filling, and the same for the same seed."""
    lo, hi = input_box(channels, ranges)
    u = torch.quasirandom.SobolEngine(len(channels), scramble=True, seed=seed).draw(n, dtype=torch.float64)
    return lo + (hi - lo) * u


def uniform_inputs(channels: Sequence[Channel], n: int, seed: int,
                   ranges: Mapping[str, tuple[float, float]] | None = None) -> torch.Tensor:
    lo, hi = input_box(channels, ranges)
    u = torch.rand(n, len(channels), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return lo + (hi - lo) * u


def simulate(model: MachineModel, x: torch.Tensor, batch_size: int = 2000, desc: str = "simulate",
             progress: bool = True) -> torch.Tensor:
    """The model's outputs for ``x``, in batches, with a progress bar."""
    out = []
    with torch.no_grad():
        for start in tqdm(range(0, len(x), batch_size), desc=desc, unit="batch", disable=not progress):
            out.append(model(x[start : start + batch_size]))
    y = torch.cat(out)
    bad = ~torch.isfinite(y).all(-1)
    if bad.any():
        raise FloatingPointError(f"{int(bad.sum())} simulated samples are not finite, e.g. inputs {x[bad][0].tolist()}")
    return y
