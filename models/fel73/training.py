"""The fel73 NN surrogate, pulse energy from the 73 quads, and its lower-accuracy variants (`heron train fel73`).

Data: the nominal tracking (Fel73Simulator) at settings drawn as a BO run meets them
(:func:`settings_mixture`): half uniform over the box, where nine in ten settings do not lase, half
on the segment from the design towards a uniform point, a uniform fraction of the way, where most do.

Network: 73 → 256 → 256 → 128 → 64 → 1, ELU, a sigmoid output scaled to 0 … 3 mJ (the design gives
2.30 mJ, gradient ascent 2.32), fitted by MSE in mJ: the prior is judged, and used, on the linear
pulse energy. Tried on the same data (README): a linear output (about the same r, but negative
energies where nothing lases) and log-energy targets (exp output; r on the box 0.1–0.4: the fit
spends itself on ten decades of noise floor).

Optimum mining: in 73 dimensions a network fitted to random samples has false peaks, where it
predicts its ceiling and nothing lases, and a BO prior goes straight to its own optima. So after
the fit, ``mining_rounds`` times: gradient ascent on the network from ``mining_starts`` settings
(half uniform, half of the mixture) finds its optima, the tracking tells what they really give,
and the network is fine-tuned on the data with those points added (each ``mining_weight`` times).

Accuracy, on held-out settings no model was trained on: ``box``, uniform over the whole box (what
the campaign's prior_accuracy samples too), and ``near``, the mixture; Pearson r and MAE (mJ) of the
pulse energy. And ``optima``: what the tracking gives at the model's own optima (gradient ascent
from ``optima_starts`` uniform settings): the median and the fraction above 1 mJ.

Variants: the network trained on the first N samples, for as many Adam steps as the full model's
first fit, without mining: what a lab has with fewer samples and no search for false optima. The N
(``variant_samples``) were chosen on a sweep (1k, 3k, 10k, 30k, 100k: r on the box 0.07, 0.06,
0.14, 0.25, 0.39; README) to spread r between ~0 and the full model's.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import structlog
import torch
from pydantic import BaseModel, Field

from models.base import Channel
from models.fel73.channels import FEL73_INPUTS, PULSE_ENERGY
from models.fel73.simulator import Fel73Simulator
from models.io import save_model
from models.metrics import agreement
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from models.training.data import centred_scaling, input_box, simulate
from models.training.fit import FitConfig, TrainingRun, fit
from models.training.plots import parity_plot

log = structlog.get_logger(__name__)

MAX_ENERGY_MJ = 3.0  # the sigmoid output's top: above the design (2.30) and gradient ascent (2.32)
SIMULATE_BATCH = 1000  # the tracking's fastest batch per setting on one core


class Fel73Training(TrainingRun):
    """Everything that determines the shipped fel73 models."""

    n_train: int = Field(300_000, gt=0)
    n_test: int = Field(10_000, gt=2)
    epochs: int = Field(15, ge=0)
    hidden: tuple[int, ...] = (256, 256, 128, 64)
    mining_rounds: int = Field(6, ge=0)
    mining_starts: int = Field(2000, gt=1)
    mining_weight: int = Field(10, gt=0)  # each mined sample counts this many times in the fine-tuning
    mining_epochs: int = Field(2, gt=0)  # passes over the data per round
    mining_lr: float = Field(5e-4, gt=0)
    ascent_steps: int = Field(150, gt=0)  # Adam steps (lr 0.02, unit-cube coordinates) to a model's optima
    optima_starts: int = Field(256, gt=0)
    variant_samples: tuple[int, ...] = (1000, 30_000, 100_000)

    @classmethod
    def quick(cls, seed: int = 0) -> Fel73Training:
        """Seconds: every step on tiny data (tests, smoke checks); its models are poor."""
        return cls(seed=seed, n_train=2000, n_test=500, epochs=2, hidden=(32, 16), mining_rounds=1,
                   mining_starts=100, mining_epochs=1, ascent_steps=10, optima_starts=32, variant_samples=(200, 1000))


def settings_mixture(n: int, seed: int) -> torch.Tensor:
    """``n`` settings ``[n, 73]`` (kG): the first half uniform over the box, the second half at
    design + f·(u − design) for a uniform point u and a uniform fraction f, then shuffled; seeded."""
    low, high = input_box(FEL73_INPUTS)
    design = torch.tensor([c.default for c in FEL73_INPUTS], dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    u = low + (high - low) * torch.rand(n, len(FEL73_INPUTS), generator=g, dtype=torch.float64)
    fraction = torch.rand(n, 1, generator=g, dtype=torch.float64)
    fraction[: n // 2] = 1.0
    return (design + fraction * (u - design))[torch.randperm(n, generator=g)]


def uniform_settings(n: int, seed: int) -> torch.Tensor:
    low, high = input_box(FEL73_INPUTS)
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(n, len(FEL73_INPUTS), generator=g, dtype=torch.float64)


def new_surrogate(config: Fel73Training, energy: Channel, seed: int) -> SurrogateModel:
    """An untrained surrogate (weights from ``seed``) of the output ``energy``, whose network sees the
    settings scaled to [-1, 1]."""
    spec = MLPSpec(n_inputs=len(FEL73_INPUTS), n_outputs=1, hidden=config.hidden, activation="elu",
                   output_activation="sigmoid")
    torch.manual_seed(seed)
    offset, scale = centred_scaling(FEL73_INPUTS)
    return SurrogateModel(FEL73_INPUTS, [energy], spec, offset, scale, torch.zeros(1), torch.full((1,), MAX_ENERGY_MJ))


def ascend(model: torch.nn.Module, starts: torch.Tensor, steps: int, lr: float = 0.02) -> torch.Tensor:
    """The model's local optima from ``starts``: Adam on its pulse energy in unit-cube coordinates,
    clamped to the box (a prior's optima are what BO goes to first)."""
    low, high = input_box(FEL73_INPUTS)
    u = ((starts - low) / (high - low)).clone().requires_grad_(True)
    optimizer = torch.optim.Adam([u], lr=lr)
    for _ in range(steps):
        optimizer.zero_grad()
        (-model(low + (high - low) * u)[:, 0].sum()).backward()
        optimizer.step()
        with torch.no_grad():
            u.clamp_(0.0, 1.0)
    return (low + (high - low) * u).detach()


def mine_optima(model: SurrogateModel, sim: Fel73Simulator, x: torch.Tensor, y: torch.Tensor,
                config: Fel73Training, progress: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The mining rounds (module docstring); returns the mined settings and their tracked energies."""
    column = sim.output_names.index(PULSE_ENERGY)
    mined_x, mined_y = [], []
    for round_ in range(config.mining_rounds):
        seed = config.seed * 1000 + 500 + round_
        half = config.mining_starts // 2
        starts = torch.cat([uniform_settings(half, seed), settings_mixture(config.mining_starts - half, seed)])
        found = ascend(model, starts, config.ascent_steps)
        mined_x.append(found)
        mined_y.append(simulate(sim, found, SIMULATE_BATCH, progress=False)[:, [column]])
        with torch.no_grad():
            log.info("mining round", round=round_, predicted=float(model(found).mean()),
                     tracked=float(mined_y[-1].mean()))
        fit_config = FitConfig(epochs=config.mining_epochs, batch_size=config.batch_size, lr=config.mining_lr,
                               lr_final=config.mining_lr / 10, seed=seed)
        fit(model, torch.cat([x, *mined_x * config.mining_weight]), torch.cat([y, *mined_y * config.mining_weight]),
            fit_config, progress=progress, desc=f"mining round {round_ + 1}/{config.mining_rounds}")
    if not mined_x:
        return x[:0], y[:0]
    return torch.cat(mined_x), torch.cat(mined_y)


def optima_quality(model: torch.nn.Module, sim: Fel73Simulator, config: Fel73Training) -> dict[str, float]:
    """What the tracking gives at the model's own optima, from uniform starts (held-out seed)."""
    found = ascend(model, uniform_settings(config.optima_starts, config.seed + 3), config.ascent_steps)
    with torch.no_grad():
        predicted = model(found)[:, 0]
        tracked = sim(found)[:, sim.output_names.index(PULSE_ENERGY)]
    return {"median_mJ": float(tracked.median()), "above_1mJ": float((tracked > 1.0).double().mean()),
            "predicted_median_mJ": float(predicted.median())}


def accuracy(model: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> dict[str, float | None]:
    """Pearson r and MAE (mJ) of the model's pulse energy against ``y`` ``[n]``."""
    with torch.no_grad():
        return agreement(model(x)[:, 0], y)


class ModelRow(BaseModel):
    name: str
    samples: int  # tracked settings it was fitted on, mined ones included
    epochs: int
    adam_steps: int  # of the first fit
    mined: int
    box: dict[str, float | None]
    near: dict[str, float | None]
    optima: dict[str, float]
    design_mJ: float


class Fel73Report(BaseModel):
    config: Fel73Training
    simulator_design_mJ: float
    lasing_fraction: dict[str, float]  # of the held-out sets, > 0.1 mJ
    models: list[ModelRow]
    runtime_s: dict[str, float]
    paths: dict[str, str]

    def markdown(self) -> str:
        c = self.config
        lines = [
            "# fel73 surrogates: accuracy against the tracking",
            "",
            f"Trained on {c.n_train} tracked settings (seed {c.seed}); held out: `box`, {c.n_test} uniform settings "
            f"of the whole box (seed {c.seed + 1}, {self.lasing_fraction['box']:.1%} lase > 0.1 mJ), and `near`, "
            f"{c.n_test} of the training mixture (seed {c.seed + 2}, {self.lasing_fraction['near']:.1%} lase). "
            f"Pulse energy in mJ; the tracking gives {self.simulator_design_mJ:.3f} mJ at the design.",
            "",
            f"Optima: the tracking at the model's own optima, gradient ascent from {c.optima_starts} uniform "
            f"settings (seed {c.seed + 3}): median, and the fraction above 1 mJ.",
            "",
            "| model | samples (mined) | epochs | Adam steps | r (box) | MAE (box) | r (near) | MAE (near) "
            "| at the design | optima: median, > 1 mJ |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for m in self.models:
            lines.append(
                f"| {m.name} | {m.samples} ({m.mined}) | {m.epochs} | {m.adam_steps} | {_fmt(m.box['r'])} | "
                f"{_fmt(m.box['mae'])} | {_fmt(m.near['r'])} | {_fmt(m.near['mae'])} | {m.design_mJ:.3f} | "
                f"{m.optima['median_mJ']:.3g} mJ, {m.optima['above_1mJ']:.0%} |"
            )
        lines += ["", "Runtime (s): " + ", ".join(f"{k} {v:.0f}" for k, v in self.runtime_s.items()), ""]
        return "\n".join(lines)


def _fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


def train(out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
    """The registry's trainer: `heron train fel73`. Returns the accuracy table (markdown)."""
    config = Fel73Training.quick(seed) if quick else Fel73Training(seed=seed)
    report = train_fel73(config, out, progress=progress)
    return report.markdown() + f"\nfiles: {', '.join(report.paths.values())}"


def train_fel73(config: Fel73Training, out: str | Path, progress: bool = True) -> Fel73Report:
    """Regenerate the data, train the full model and the variants, save them under ``out``."""
    out = Path(out)
    clock = {"start": time.perf_counter()}
    sim = Fel73Simulator()
    energy = sim.outputs[sim.output_names.index(PULSE_ENERGY)]
    x = settings_mixture(config.n_train, config.seed)
    column = sim.output_names.index(PULSE_ENERGY)
    y = simulate(sim, x, SIMULATE_BATCH, desc="track train", progress=progress)[:, [column]]
    tests = {"box": uniform_settings(config.n_test, config.seed + 1),
             "near": settings_mixture(config.n_test, config.seed + 2)}
    truth = {k: simulate(sim, v, SIMULATE_BATCH, desc=f"track {k}", progress=progress)[:, column]
             for k, v in tests.items()}
    clock["simulate"] = time.perf_counter()

    full_steps = config.epochs * math.ceil(config.n_train / config.batch_size)
    runs = [("fel73", config.n_train, config.epochs)]
    for n in config.variant_samples:  # as many Adam steps as the full model, over fewer samples
        runs.append((f"fel73_samples_{n}", n, max(1, round(full_steps / math.ceil(n / config.batch_size)))))
    rows, models, paths = [], {}, {}
    for i, (name, n, epochs) in enumerate(runs):
        model = new_surrogate(config, energy, seed=config.seed * 1000 + i)
        fit_config = config.full_fit(config.seed + i, epochs)
        fit(model, x[:n], y[:n], fit_config, progress=progress, desc=f"train {name}")
        mined = mine_optima(model, sim, x, y, config, progress)[0] if name == "fel73" else x[:0]
        model.eval()
        design = float(model(sim.defaults()[None])[0, 0].detach())
        row = ModelRow(name=name, samples=n + len(mined), epochs=epochs, mined=len(mined),
                       adam_steps=epochs * math.ceil(n / config.batch_size),
                       box=accuracy(model, tests["box"], truth["box"]),
                       near=accuracy(model, tests["near"], truth["near"]),
                       optima=optima_quality(model, sim, config), design_mJ=design)
        log.info("fel73 model trained", **row.model_dump())
        metadata = {"trained_by": "heron train fel73", "simulator": "models.fel73.Fel73Simulator",
                    "training": config.model_dump(mode="json"), "fit": fit_config.model_dump(mode="json"),
                    "samples": row.samples, "mined": row.mined,
                    "accuracy_held_out": {"box": row.box, "near": row.near, "optima": row.optima}}
        paths[name] = str(save_model(model, out / name, metadata=metadata).relative_to(out))
        rows.append(row)
        models[name] = model
        clock[f"train {name}"] = time.perf_counter()

    stamps = list(clock.values())
    runtime = {k: t - prev for k, t, prev in zip(list(clock)[1:], stamps[1:], stamps[:-1])}
    runtime["total"] = stamps[-1] - stamps[0]
    report = Fel73Report(config=config, simulator_design_mJ=energy.default,
                         lasing_fraction={k: float((v > 0.1).double().mean()) for k, v in truth.items()},
                         models=rows, runtime_s=runtime, paths=paths)
    (out / "fel73" / "accuracy.md").write_text(report.markdown())
    (out / "fel73" / "accuracy.json").write_text(json.dumps(report.model_dump(mode="json"), indent=2))
    plot_accuracy(models, tests["box"], truth["box"], out / "fel73" / "accuracy.png")
    return report


def plot_accuracy(models: dict[str, SurrogateModel], x: torch.Tensor, y: torch.Tensor, path: Path) -> None:
    """Predicted against tracked pulse energy on the box's held-out settings, one panel per model."""
    with torch.no_grad():
        panels = {name: (y, model(x)[:, 0]) for name, model in models.items()}
    parity_plot(panels, path, truth_label="tracking (mJ)", model_label="surrogate (mJ)", limits=(0, MAX_ENERGY_MJ),
                unit="mJ", mae_digits=3)
