"""The injector surrogate and its graded variants, trained on the simulator, as in the paper.

The full model is the paper's shape: nine ELU hidden layers of up to 300 nodes, dropout 0.05 after
hidden layers 2–7, here tapered (48 … 300 … 12) so the state dict stays under 1 MB, and with an exp
output: beam sizes span three decades, so the network fits their logs and a 40 µm beam counts by its
relative error, not lost beside 10 mm ones. It is trained on a scrambled Sobol sample of the 16-input
box; accuracy is measured on a separate uniform sample.

The variants stand in for the paper's models trained for 1, 2 and 10 epochs (its Table of model
accuracies: r −0.13, 0.35, 0.69), shipped as ``injector_poor``, ``injector_fair`` and
``injector_good``. They have the full model's architecture and are trained on the first
``variant_samples`` training samples in batches of ``variant_batch_size`` at a constant learning
rate, an epoch being one pass (20 Adam steps). Our epochs are not the paper's, so the rule picks by
accuracy, not by epoch count: every restart is checkpointed at each entry of ``variant_epoch_grid``
(0: the initial weights), each checkpoint is scored where the studies use the priors (on the
13-variable box of the paper's range table, ``THIRTEEN_D_RANGES``, against the full model, which is
the studies' truth), and each grade ships the checkpoint of lowest MAE among those whose r lies
within ``variant_r_tolerance`` of the paper's r (the one of nearest r if none does). The held-out r
and MAE on the 16-input box, against the simulator, are reported beside it.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import structlog
import torch
from pydantic import BaseModel, Field, model_validator
from tqdm.auto import tqdm

from models.injector.channels import INJECTOR_INPUTS, INJECTOR_OUTPUTS, THIRTEEN_D_RANGES, objective_mm
from models.injector.landscape import box_inputs
from models.injector.simulator import InjectorSimulator
from models.io import save_model
from models.metrics import agreement, spread
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from models.training.data import centred_scaling, simulate, sobol_inputs, uniform_inputs
from models.training.fit import FitConfig, TrainingRun, fit
from models.training.plots import parity_plot

log = structlog.get_logger(__name__)

INJECTOR_SPEC = MLPSpec(
    n_inputs=len(INJECTOR_INPUTS),
    n_outputs=len(INJECTOR_OUTPUTS),
    hidden=(48, 96, 192, 300, 192, 96, 48, 24, 12),
    activation="elu",
    dropout=0.05,
    dropout_after=(2, 3, 4, 5, 6, 7),
    output_activation="exp",  # sizes and emittances span three decades: the network learns their logs
)


class InjectorTraining(TrainingRun):
    """Everything that determines the shipped injector models."""

    n_train: int = Field(100_000, gt=0)
    n_test: int = Field(10_000, gt=2)
    epochs: int = Field(30, ge=0)
    # grade → the paper's r of the model it stands in for (1, 2 and 10 epochs); shipped as injector_<grade>
    variant_grades: dict[str, float] = {"poor": -0.13, "fair": 0.35, "good": 0.69}
    variant_epoch_grid: tuple[int, ...] = (0, 1, 2, 5, 10, 20, 40, 80)  # checkpoints of every restart
    variant_r_tolerance: float = Field(0.05, gt=0)
    variant_restarts: int = Field(10, gt=0)
    variant_samples: int = Field(1280, gt=0)
    variant_batch_size: int = Field(64, gt=0)
    variant_lr: float = Field(5e-4, gt=0)
    # uniform settings of the 13-variable box on which a checkpoint's r and MAE select the shipped ones
    variant_selection_samples: int = Field(10_000, gt=1)

    @model_validator(mode="after")
    def _grid_rises(self) -> InjectorTraining:
        grid = self.variant_epoch_grid
        if not grid or grid[0] < 0 or any(b <= a for a, b in zip(grid, grid[1:])):
            raise ValueError("variant_epoch_grid: give rising epoch counts from 0 up")
        return self

    @classmethod
    def quick(cls, seed: int = 0) -> InjectorTraining:
        """A tiny run that exercises every step in seconds (tests, smoke checks); its models are poor."""
        return cls(
            seed=seed,
            n_train=512,
            n_test=256,
            epochs=2,
            variant_epoch_grid=(0, 1, 2),
            variant_restarts=2,
            variant_samples=128,
            variant_batch_size=64,
            variant_selection_samples=128,
        )


def new_surrogate(y_train: torch.Tensor, seed: int) -> SurrogateModel:
    """An untrained surrogate (weights from ``seed``): inputs normalized to [−1, 1], outputs in units of
    their geometric mean (no offset, so the exp output keeps them positive)."""
    offset, half = centred_scaling(INJECTOR_INPUTS)
    torch.manual_seed(seed)
    scale = torch.exp(torch.log(y_train).mean(0))
    output_offset = torch.zeros_like(scale)
    return SurrogateModel(INJECTOR_INPUTS, INJECTOR_OUTPUTS, INJECTOR_SPEC, offset, half, output_offset, scale)


def accuracy(model: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> dict[str, dict[str, float | None]]:
    """Pearson r and MAE of every output and of the objective f (mm), against the simulator."""
    model.eval()
    with torch.no_grad():
        p = model(x)
    table = {c.name: agreement(p[:, i], y[:, i]) for i, c in enumerate(INJECTOR_OUTPUTS)}
    table["f"] = agreement(objective_mm(p), objective_mm(y))
    return table


class Checkpoint(BaseModel):
    """One restart of a variant after ``epochs`` epochs: held-out r and MAE against the simulator (``r``,
    ``mae``), and on the 13-variable box against the full model (``box_r``, ``box_mae``), which select."""

    restart: int
    epochs: int
    r: float
    mae: float
    box_r: float
    box_mae: float


class VariantRow(BaseModel):
    grade: str
    target_r: float  # the paper's r for the model this grade stands in for
    shipped: Checkpoint
    within_tolerance: int  # checkpoints whose box r lay within the tolerance of target_r


def select_checkpoint(checkpoints: Sequence[Checkpoint], target_r: float, tolerance: float) -> Checkpoint:
    """The rule: lowest box MAE among the checkpoints whose box r is within ``tolerance`` of ``target_r``
    (fewer epochs breaking a tie); the nearest box r if none is."""
    near = [c for c in checkpoints if abs(c.box_r - target_r) <= tolerance]
    if near:
        return min(near, key=lambda c: (c.box_mae, c.epochs))
    return min(checkpoints, key=lambda c: abs(c.box_r - target_r))


class InjectorReport(BaseModel):
    config: InjectorTraining
    full: dict[str, dict[str, float]]
    runtime_s: dict[str, float]
    paths: dict[str, str]

    def markdown(self) -> str:
        lines = [
            "# Injector surrogate: accuracy against the simulator",
            "",
            f"Held-out: {self.config.n_test} uniform samples of the 16-input box (seed {self.config.seed + 1}).",
            "f = √(σx² + σy²) + |σx − σy| in mm.",
            "",
            "| output | r | MAE |",
            "|---|---|---|",
            *[f"| {name} | {v['r']:.3f} | {v['mae']:.4g} |" for name, v in self.full.items()],
            "",
            "Runtime (s): " + ", ".join(f"{k} {v:.0f}" for k, v in self.runtime_s.items()),
            "",
        ]
        return "\n".join(lines)


class VariantReport(BaseModel):
    config: InjectorTraining
    checkpoints: list[Checkpoint]
    variants: list[VariantRow]
    box_f_std: float  # the full model's f spread on the box (mm): what bounds a prior's MAE at a given r
    runtime_s: float

    def mae_floor(self, r: float) -> float:
        """The least MAE of any predictor with Pearson r against f, were the errors Gaussian:
        √(2/π) · σ_f · √(1 − r²), reached by r²·f plus independent noise."""
        return math.sqrt(2 / math.pi) * self.box_f_std * math.sqrt(1 - r**2)

    def markdown(self) -> str:
        c = self.config
        lines = [
            "# Injector variants: priors of graded accuracy",
            "",
            f"{c.variant_restarts} restarts, each checkpointed after {', '.join(map(str, c.variant_epoch_grid))} "
            f"epochs ({c.variant_samples} samples, batch {c.variant_batch_size}, constant lr {c.variant_lr:g}).",
            f"Box: {c.variant_selection_samples} uniform samples of the 13 variables of the paper's range table "
            f"(seed {c.seed + 2}), against the full model. Held-out: against the simulator, as for the full model.",
            f"Rule: per grade, the lowest box MAE among checkpoints with box r within {c.variant_r_tolerance:g} of "
            "the paper's r; the nearest r if none.",
            "",
            "| epochs | box r ± spread | box MAE ± spread (mm) | held-out r ± spread | held-out MAE ± spread (mm) |",
            "|---|---|---|---|---|",
        ]
        for epochs in c.variant_epoch_grid:
            at = [k for k in self.checkpoints if k.epochs == epochs]
            stats = [spread([getattr(k, key) for k in at]) for key in ("box_r", "box_mae", "r", "mae")]
            lines.append(f"| {epochs} | " + " | ".join(f"{m:.2f} ± {s:.2f}" for m, s in stats) + " |")
        lines += [
            "",
            "| shipped | paper's r | restart, epochs | box r | box MAE (mm) | MAE floor at the paper's r (mm) "
            "| held-out r | held-out MAE (mm) | checkpoints within tolerance |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in self.variants:
            k = row.shipped
            lines.append(
                f"| injector_{row.grade} | {row.target_r:.2f} | {k.restart}, {k.epochs} | {k.box_r:.2f} "
                f"| {k.box_mae:.2f} | {self.mae_floor(row.target_r):.2f} | {k.r:.2f} | {k.mae:.2f} "
                f"| {row.within_tolerance} |"
            )
        lines += [
            "",
            f"MAE floor: √(2/π) · σ_f · √(1 − r²) with σ_f = {self.box_f_std:.2f} mm, the full model's spread of f "
            "on the box: no predictor with that r has a lower MAE if its errors are Gaussian.",
            "",
            f"Runtime: {self.runtime_s:.0f} s",
            "",
        ]
        return "\n".join(lines)


def train(out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
    """The registry's trainer: `heron train injector`. Returns the accuracy tables (markdown)."""
    config = InjectorTraining.quick(seed) if quick else InjectorTraining(seed=seed)
    report, variants = train_injector(config, out, progress=progress)
    return report.markdown() + "\n" + variants.markdown() + f"\nfiles: {', '.join(report.paths.values())}"


def training_data(config: InjectorTraining, n: int, progress: bool = True) -> tuple[torch.Tensor, ...]:
    """The first ``n`` training samples and the held-out set: (x, y, x_test, y_test)."""
    sim = InjectorSimulator()
    x = sobol_inputs(INJECTOR_INPUTS, n, seed=config.seed)
    x_test = uniform_inputs(INJECTOR_INPUTS, config.n_test, seed=config.seed + 1)
    return (
        x,
        simulate(sim, x, desc="simulate train", progress=progress),
        x_test,
        simulate(sim, x_test, desc="simulate test", progress=progress),
    )


def train_injector(
    config: InjectorTraining, out: str | Path, progress: bool = True
) -> tuple[InjectorReport, VariantReport]:
    """Regenerate the data, train the full model and the variants, save all of them under ``out``."""
    out = Path(out)
    clock = {"start": time.perf_counter()}
    x, y, x_test, y_test = training_data(config, config.n_train, progress)
    clock["simulate"] = time.perf_counter()

    full = new_surrogate(y, seed=config.seed)
    fit_config = config.full_fit(config.seed)
    fit(full, x, y, fit_config, progress=progress, desc="train injector")
    full_accuracy = accuracy(full, x_test, y_test)
    clock["train full"] = time.perf_counter()
    save_model(full, out / "injector", metadata=_metadata(config, fit_config.model_dump(mode="json"), full_accuracy))
    log.info("injector trained", r=full_accuracy["f"]["r"], mae_mm=full_accuracy["f"]["mae"])
    variants, models = train_variants(config, (x, y, x_test, y_test), full, out, progress)
    clock["train variants"] = time.perf_counter()

    runtime = {k: clock[k] - prev for (k, prev) in zip(list(clock)[1:], list(clock.values())[:-1])}
    runtime["total"] = clock["train variants"] - clock["start"]
    paths = {name: f"{name}/model.yaml" for name in ("injector", *models)}
    report = InjectorReport(config=config, full=full_accuracy, runtime_s=runtime, paths=paths)
    (out / "injector" / "accuracy.md").write_text(report.markdown())
    (out / "injector" / "accuracy.json").write_text(json.dumps(report.model_dump(mode="json"), indent=2))
    plot_accuracy({"injector": full, **models}, x_test, y_test, out / "injector" / "accuracy.png")
    return report, variants


def train_variants(
    config: InjectorTraining,
    data: tuple[torch.Tensor, ...],
    full: torch.nn.Module,
    out: Path,
    progress: bool = True,
) -> tuple[VariantReport, dict[str, SurrogateModel]]:
    """Train every restart through the epoch grid, ship one checkpoint per grade (the module's rule)
    as ``out/injector_<grade>``, and write the table to ``out/injector/variants.{md,json}``.
    ``data``: (x, y, x_test, y_test) of ``training_data``; the first ``variant_samples`` are used."""
    started = time.perf_counter()
    x, y, x_test, y_test = data
    x, y = x[: config.variant_samples], y[: config.variant_samples]
    x_box = box_inputs(THIRTEEN_D_RANGES, config.variant_selection_samples, seed=config.seed + 2)
    with torch.no_grad():
        f_box = objective_mm(full.eval()(x_box))
    checkpoints: list[Checkpoint] = []
    models: dict[tuple[int, int], SurrogateModel] = {}
    grid = config.variant_epoch_grid
    bar = tqdm(total=config.variant_restarts * len(grid), desc="variants", unit="checkpoint", disable=not progress)
    for restart in range(config.variant_restarts):
        seed = config.seed * 10_000 + restart
        model, done = new_surrogate(y, seed=seed), 0
        for epochs in grid:
            if epochs > done:  # train on from the last checkpoint, with its own shuffling seed
                fit(
                    model,
                    x,
                    y,
                    FitConfig(
                        epochs=epochs - done,
                        batch_size=config.variant_batch_size,
                        lr=config.variant_lr,
                        lr_final=config.variant_lr,
                        seed=seed + done,
                    ),
                    progress=False,
                )
                done = epochs
            checkpoints.append(_score(model, restart, epochs, (x_test, y_test), (x_box, f_box)))
            models[restart, epochs] = copy.deepcopy(model)
            bar.update()
    bar.close()

    rows, shipped = [], {}
    for grade, target in config.variant_grades.items():
        pick = select_checkpoint(checkpoints, target, config.variant_r_tolerance)
        near = sum(abs(c.box_r - target) <= config.variant_r_tolerance for c in checkpoints)
        rows.append(VariantRow(grade=grade, target_r=target, shipped=pick, within_tolerance=near))
        name = f"injector_{grade}"
        shipped[name] = models[pick.restart, pick.epochs]
        training = {
            "restart": pick.restart,
            "epochs": pick.epochs,
            "seed": config.seed * 10_000 + pick.restart,
            "samples": config.variant_samples,
            "batch_size": config.variant_batch_size,
            "lr": config.variant_lr,
        }
        save_model(shipped[name], out / name, metadata=_metadata(config, training, {"f": pick.model_dump()}))
        log.info(
            "variant shipped",
            name=name,
            epochs=pick.epochs,
            box_r=round(pick.box_r, 3),
            box_mae_mm=round(pick.box_mae, 3),
        )
    report = VariantReport(
        config=config,
        checkpoints=checkpoints,
        variants=rows,
        box_f_std=float(f_box.std()),
        runtime_s=time.perf_counter() - started,
    )
    (out / "injector").mkdir(parents=True, exist_ok=True)
    (out / "injector" / "variants.md").write_text(report.markdown())
    (out / "injector" / "variants.json").write_text(json.dumps(report.model_dump(mode="json"), indent=2))
    return report, shipped


def _score(
    model: SurrogateModel,
    restart: int,
    epochs: int,
    held_out: tuple[torch.Tensor, torch.Tensor],
    box: tuple[torch.Tensor, torch.Tensor],
) -> Checkpoint:
    f = accuracy(model, *held_out)["f"]
    with torch.no_grad():
        f_box = objective_mm(model(box[0]))  # in eval mode: accuracy() set it
    on_box = agreement(f_box, box[1])
    scores = {"r": f["r"], "mae": f["mae"], "box_r": on_box["r"], "box_mae": on_box["mae"]}
    if any(v is None for v in scores.values()):
        raise FloatingPointError(f"restart {restart} after {epochs} epochs predicts a constant f")
    return Checkpoint(restart=restart, epochs=epochs, **scores)


def plot_accuracy(models: Mapping[str, torch.nn.Module], x: torch.Tensor, y: torch.Tensor, path: Path) -> None:
    """Predicted against simulated f on the held-out set, one panel per shipped model."""
    truth = objective_mm(y)
    with torch.no_grad():
        panels = {name: (truth, objective_mm(model(x))) for name, model in models.items()}
    parity_plot(panels, path, truth_label="simulator f (mm)", model_label="surrogate f (mm)",
                limits=(0.0, float(truth.quantile(0.99))), unit="mm")


def _metadata(config: InjectorTraining, training: dict, acc: dict) -> dict:
    return {
        "trained_by": "heron train injector",
        "simulator": "models.injector.InjectorSimulator",
        "training": config.model_dump(mode="json"),
        "fit": training,
        "accuracy_held_out": acc,
    }
