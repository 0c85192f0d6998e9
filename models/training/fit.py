"""Fitting a SurrogateModel's network to simulated data in its normalized space, reproducibly."""

from __future__ import annotations

import math

import torch
from pydantic import BaseModel, ConfigDict, Field
from tqdm.auto import tqdm

from models.surrogate import SurrogateModel


class FitConfig(BaseModel):
    """Adam; the learning rate rises linearly over ``warmup_steps``, then decays as a cosine to ``lr_final``.

    The loss is the MSE in the network's own output space: before its output activation when that is
    ``exp`` (so log y is fitted, and a small beam counts by its relative error), after it otherwise.
    """

    model_config = ConfigDict(frozen=True)

    epochs: int = Field(ge=0)
    batch_size: int = Field(256, gt=0)
    lr: float = Field(1e-3, gt=0)
    lr_final: float = Field(1e-5, ge=0)
    warmup_steps: int = Field(0, ge=0)
    seed: int = 0


class TrainingRun(BaseModel):
    """What every trainer's config sets: the seed, the data's size and the full model's Adam budget
    (each trainer's own defaults; the same values give the same weights)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = 0
    n_train: int = Field(gt=0)
    n_test: int = Field(gt=2)  # r needs 3 distinct predictions
    epochs: int = Field(ge=0)
    batch_size: int = Field(256, gt=0)
    lr: float = Field(2e-3, gt=0)

    def full_fit(self, seed: int, epochs: int | None = None) -> FitConfig:
        """The full model's fit (`epochs` instead of its own, if given), its batches drawn from `seed`."""
        return FitConfig(epochs=self.epochs if epochs is None else epochs, batch_size=self.batch_size, lr=self.lr,
                         seed=seed)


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
    progress: bool = True,
    desc: str = "train",
) -> list[float]:
    """Train ``model.net`` on (x, y) in PV units; returns the mean loss of every epoch."""
    generator = torch.Generator().manual_seed(config.seed)
    dtype = next(model.net.parameters()).dtype
    z = ((x - model.input_offset) / model.input_scale).to(dtype)
    t = ((y - model.output_offset) / model.output_scale).to(dtype)
    net: torch.nn.Module = model.net
    if model.spec.output_activation == "exp":
        if (t <= 0).any():
            raise ValueError("an exp output needs targets above the output offset")
        net, t = model.net[:-1], torch.log(t)  # fit the pre-activation to log of the target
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
            loss = ((net(z[idx]) - t[idx]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            running += float(loss.detach()) * len(idx)
        history.append(running / len(z))
        bar.set_postfix(loss=f"{history[-1]:.3g}")
    model.eval()
    return history
