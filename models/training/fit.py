"""Fitting a SurrogateModel's network to simulated data in its normalized space, reproducibly."""

from __future__ import annotations

import math

import torch
from pydantic import BaseModel, ConfigDict, Field
from tqdm.auto import tqdm

from models.surrogate import SurrogateModel


class FitConfig(BaseModel):
    """Adam; the learning rate rises linearly over ``warmup_steps``, then decays as a cosine to ``lr_final``."""

    model_config = ConfigDict(frozen=True)

    epochs: int = Field(ge=0)
    batch_size: int = Field(256, gt=0)
    lr: float = Field(1e-3, gt=0)
    lr_final: float = Field(1e-5, ge=0)
    warmup_steps: int = Field(0, ge=0)
    relative_weight: float = Field(0.0, ge=0)  # weight of the squared relative error beside the MSE
    seed: int = 0


def _lr_factor(step: int, total: int, config: FitConfig) -> float:
    """Learning rate of optimizer step ``step + 1`` relative to ``config.lr``."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, total - config.warmup_steps)
    final = config.lr_final / config.lr
    return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * progress))


def fit(
    model: SurrogateModel,
    x: torch.Tensor,
    y: torch.Tensor,
    config: FitConfig,
    floors: torch.Tensor | None = None,
    progress: bool = True,
    desc: str = "train",
) -> list[float]:
    """Train ``model.net`` on (x, y) in PV units; returns the mean loss of every epoch.

    With ``relative_weight`` w the loss per sample and output is (ŷ − y)²/s² · (1 + w·s²/(|y| + floor)²),
    s the output scale: small beams then count by their relative error, large ones by their absolute.
    """
    generator = torch.Generator().manual_seed(config.seed)
    dtype = next(model.net.parameters()).dtype
    z = ((x - model.input_offset) / model.input_scale).to(dtype)
    t = ((y - model.output_offset) / model.output_scale).to(dtype)
    weight = torch.ones_like(t)
    if config.relative_weight > 0:
        floors = torch.zeros(y.shape[-1], dtype=torch.float64) if floors is None else floors
        weight = weight + config.relative_weight * (model.output_scale / (y.abs() + floors)).to(dtype) ** 2
    optimizer = torch.optim.Adam(model.net.parameters(), lr=config.lr)
    steps_per_epoch = math.ceil(len(z) / config.batch_size)
    total = max(1, config.epochs * steps_per_epoch)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: _lr_factor(step, total, config))
    model.train()
    history = []
    bar = tqdm(range(config.epochs), desc=desc, unit="epoch", disable=not progress, leave=False)
    for _ in bar:
        order = torch.randperm(len(z), generator=generator)
        running = 0.0
        for start in range(0, len(z), config.batch_size):
            idx = order[start : start + config.batch_size]
            loss = (weight[idx] * (model.net(z[idx]) - t[idx]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            running += float(loss.detach()) * len(idx)
        history.append(running / len(z))
        bar.set_postfix(loss=f"{history[-1]:.3g}")
    model.eval()
    return history
