"""The injector surrogate and its low-accuracy variants, trained on the simulator, as in the paper.

The full model is the paper's shape: nine ELU hidden layers of up to 300 nodes, dropout 0.05 after
hidden layers 2–7, here tapered (48 … 300 … 12) so the state dict stays under 1 MB, and with an exp
output: beam sizes span three decades, so the network fits their logs and a 40 µm beam counts by its
relative error, not lost beside 10 mm ones. It is trained on a scrambled Sobol sample of the 16-input
box; accuracy is measured on a separate uniform sample.

The variants reproduce the paper's Table of models trained for 1, 2 and 10 epochs: the same
architecture, where an epoch is one pass over the first ``variant_samples`` training samples in
batches of ``variant_batch_size`` at a constant learning rate: 20 Adam steps per epoch, chosen so that
1, 2 and 10 epochs span the paper's range of prior quality (poor, fair, good).
Each is restarted from several seeds; the table gives mean ± standard deviation over the restarts.
The shipped restart of each variant is the one whose r is closest to the paper's r for that number of
epochs (−0.13, 0.35, 0.69), measured where the paper's studies use the priors: on the simulation
study's 11-variable box (``SIMULATION_STUDY_RANGES``), against the full model, which is the studies'
truth. The studies need priors of those qualities, an anti-correlated one among them, and picking by
target r (not, say, the median restart) is what gives them. The held-out r on the 16-input box,
against the simulator, is reported beside it; the two differ by up to 0.12 for one network. One pass
of 20 Adam steps already lifts r to 0.24 ± 0.08 on the study box, so the anti-correlated prior is a
0-epoch variant (the initial weights), shipped as ``injector_epochs_0``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path

import structlog
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from tqdm.auto import tqdm

from models.injector.channels import INJECTOR_INPUTS, INJECTOR_OUTPUTS, SIMULATION_STUDY_RANGES, objective_mm
from models.injector.landscape import box_inputs
from models.injector.simulator import InjectorSimulator
from models.io import save_model
from models.metrics import mae, pearson, spread
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from models.training.data import input_box, simulate, sobol_inputs, uniform_inputs
from models.training.fit import FitConfig, fit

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


class InjectorTraining(BaseModel):
    """Everything that determines the shipped injector models; the same values give the same weights."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = 0
    n_train: int = Field(100_000, gt=0)
    n_test: int = Field(10_000, gt=1)
    epochs: int = Field(30, ge=0)
    batch_size: int = Field(256, gt=0)
    lr: float = Field(2e-3, gt=0)
    # 0 epochs: the initial weights, untrained; the paper's 1-epoch models (r = -0.13 ± 0.13) were no better
    variant_epochs: tuple[int, ...] = (0, 1, 2, 10)
    variant_target_r: tuple[float, ...] = (-0.13, -0.13, 0.35, 0.69)  # the paper's r of each; nearest restart ships
    variant_restarts: int = Field(20, gt=0)
    variant_samples: int = Field(1280, gt=0)
    variant_batch_size: int = Field(64, gt=0)
    variant_lr: float = Field(5e-4, gt=0)
    variant_warmup_steps: int = Field(0, ge=0)
    # uniform settings of the simulation study's box on which a variant's r selects the shipped restart
    variant_selection_samples: int = Field(10_000, gt=1)

    @model_validator(mode="after")
    def _one_target_per_variant(self) -> InjectorTraining:
        if len(self.variant_target_r) != len(self.variant_epochs):
            raise ValueError("variant_target_r: give one target r per entry of variant_epochs")
        return self

    @classmethod
    def quick(cls, seed: int = 0) -> InjectorTraining:
        """A tiny run that exercises every step in seconds (tests, smoke checks); its models are poor."""
        return cls(seed=seed, n_train=512, n_test=256, epochs=2, variant_epochs=(0, 2), variant_target_r=(-0.13, 0.35),
                   variant_restarts=3, variant_samples=128, variant_batch_size=64, variant_selection_samples=128)


def new_surrogate(y_train: torch.Tensor, seed: int) -> SurrogateModel:
    """An untrained surrogate (weights from ``seed``): inputs normalized to [−1, 1], outputs in units of
    their geometric mean (no offset, so the exp output keeps them positive)."""
    lo, hi = input_box(INJECTOR_INPUTS)
    half = torch.where(hi > lo, (hi - lo) / 2, torch.ones_like(hi))  # fixed inputs: any non-zero scale
    torch.manual_seed(seed)
    scale = torch.exp(torch.log(y_train).mean(0))
    return SurrogateModel(
        INJECTOR_INPUTS, INJECTOR_OUTPUTS, INJECTOR_SPEC, (hi + lo) / 2, half, torch.zeros_like(scale), scale
    )


def accuracy(model: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> dict[str, dict[str, float | None]]:
    """Pearson r and MAE of every output and of the objective f (mm), against the simulator."""
    model.eval()
    with torch.no_grad():
        p = model(x)
    table = {
        c.name: {"r": pearson(p[:, i], y[:, i]), "mae": mae(p[:, i], y[:, i])} for i, c in enumerate(INJECTOR_OUTPUTS)
    }
    table["f"] = {"r": pearson(objective_mm(p), objective_mm(y)), "mae": mae(objective_mm(p), objective_mm(y))}
    return table


class VariantRow(BaseModel):
    """One variant's restarts: held-out r and MAE against the simulator (``r``, ``mae``) and on the
    simulation study's box against the full model (``study_r``, ``study_mae``), which selects."""

    epochs: int
    r_mean: float
    r_std: float
    mae_mean: float
    mae_std: float
    study_r_mean: float
    study_r_std: float
    study_mae_mean: float
    study_mae_std: float
    restarts: list[dict[str, float]]
    shipped_restart: int


class InjectorReport(BaseModel):
    config: InjectorTraining
    full: dict[str, dict[str, float]]
    variants: list[VariantRow]
    runtime_s: dict[str, float]
    paths: dict[str, str]

    def markdown(self) -> str:
        lines = [
            "# Injector surrogates: accuracy against the simulator",
            "",
            f"Held-out: {self.config.n_test} uniform samples of the 16-input box (seed {self.config.seed + 1}).",
            f"Study box: {self.config.variant_selection_samples} uniform samples of the simulation study's 11 "
            f"variables (seed {self.config.seed + 2}), against the full model.",
            "f = √(σx² + σy²) + |σx − σy| in mm.",
            "",
            "## Full model",
            "",
            "| output | r | MAE |",
            "|---|---|---|",
            *[f"| {name} | {v['r']:.3f} | {v['mae']:.4g} |" for name, v in self.full.items()],
            "",
            f"## Variants ({self.config.variant_restarts} restarts each)",
            "",
            "| epochs | held-out r ± spread | held-out MAE ± spread (mm) | study-box r ± spread "
            "| study-box MAE ± spread (mm) | target r (paper) | shipped restart: study-box r, MAE; held-out r, MAE |",
            "|---|---|---|---|---|---|---|",
        ]
        for row, target in zip(self.variants, self.config.variant_target_r):
            shipped = row.restarts[row.shipped_restart]
            lines.append(
                f"| {row.epochs} | {row.r_mean:.2f} ± {row.r_std:.2f} | {row.mae_mean:.2f} ± {row.mae_std:.2f} "
                f"| {row.study_r_mean:.2f} ± {row.study_r_std:.2f} "
                f"| {row.study_mae_mean:.2f} ± {row.study_mae_std:.2f} "
                f"| {target:.2f} | {row.shipped_restart}: {shipped['study_r']:.2f}, {shipped['study_mae']:.2f}; "
                f"{shipped['r']:.2f}, {shipped['mae']:.2f} |"
            )
        lines += ["", "Runtime (s): " + ", ".join(f"{k} {v:.0f}" for k, v in self.runtime_s.items()), ""]
        return "\n".join(lines)


def train(out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
    """The registry's trainer: `heron train injector`. Returns the accuracy table (markdown)."""
    config = InjectorTraining.quick(seed) if quick else InjectorTraining(seed=seed)
    report = train_injector(config, out, progress=progress)
    return report.markdown() + f"\nfiles: {', '.join(report.paths.values())}"


def train_injector(config: InjectorTraining, out: str | Path, progress: bool = True) -> InjectorReport:
    """Regenerate the data, train the full model and the variants, save all of them under ``out``."""
    out = Path(out)
    clock = {"start": time.perf_counter()}
    sim = InjectorSimulator()
    x = sobol_inputs(INJECTOR_INPUTS, config.n_train, seed=config.seed)
    y = simulate(sim, x, desc="simulate train", progress=progress)
    x_test = uniform_inputs(INJECTOR_INPUTS, config.n_test, seed=config.seed + 1)
    y_test = simulate(sim, x_test, desc="simulate test", progress=progress)
    clock["simulate"] = time.perf_counter()

    full = new_surrogate(y, seed=config.seed)
    fit_config = FitConfig(epochs=config.epochs, batch_size=config.batch_size, lr=config.lr, seed=config.seed)
    fit(full, x, y, fit_config, progress=progress, desc="train injector")
    full_accuracy = accuracy(full, x_test, y_test)
    clock["train full"] = time.perf_counter()
    paths = {"injector": save_model(full, out / "injector", metadata=_metadata(config, fit_config, full_accuracy))}
    log.info("injector trained", r=full_accuracy["f"]["r"], mae_mm=full_accuracy["f"]["mae"])
    x_study = box_inputs(SIMULATION_STUDY_RANGES, config.variant_selection_samples, seed=config.seed + 2)
    with torch.no_grad():
        study = (x_study, objective_mm(full.eval()(x_study)))

    rows = []
    shipped_models = {"injector": full}
    bar = tqdm(total=len(config.variant_epochs) * config.variant_restarts, desc="variants", disable=not progress)
    for epochs, target in zip(config.variant_epochs, config.variant_target_r):
        row, model, variant_fit = _train_variant(config, epochs, target, x, y, x_test, y_test, study, bar)
        rows.append(row)
        name = f"injector_epochs_{epochs}"
        shipped_models[name] = model
        metadata = _metadata(config, variant_fit, {"f": row.restarts[row.shipped_restart]})
        paths[name] = save_model(model, out / name, metadata=metadata)
    bar.close()
    clock["train variants"] = time.perf_counter()

    runtime = {k: clock[k] - prev for (k, prev) in zip(list(clock)[1:], list(clock.values())[:-1])}
    runtime["total"] = clock["train variants"] - clock["start"]
    relative = {name: str(path.relative_to(out)) for name, path in paths.items()}
    report = InjectorReport(config=config, full=full_accuracy, variants=rows, runtime_s=runtime, paths=relative)
    (out / "injector" / "accuracy.md").write_text(report.markdown())
    (out / "injector" / "accuracy.json").write_text(json.dumps(report.model_dump(mode="json"), indent=2))
    plot_accuracy(shipped_models, x_test, y_test, out / "injector" / "accuracy.png")
    return report


def plot_accuracy(models: Mapping[str, torch.nn.Module], x: torch.Tensor, y: torch.Tensor, path: Path) -> None:
    """Predicted against simulated f on the held-out set, one panel per shipped model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = objective_mm(y)
    fig, axes = plt.subplots(1, len(models), figsize=(3.2 * len(models), 3.4), sharey=True, squeeze=False)
    for ax, (name, model) in zip(axes[0], models.items()):
        with torch.no_grad():
            predicted = objective_mm(model(x))
        ax.scatter(truth, predicted, s=2, alpha=0.3)
        top = float(truth.quantile(0.99))
        ax.plot([0, top], [0, top], "k--", lw=0.8)
        ax.set(
            title=f"{name}\nr = {pearson(predicted, truth):.2f}, MAE = {mae(predicted, truth):.2f} mm",
            xlabel="simulator f (mm)",
            xlim=(0, top),
            ylim=(min(0.0, float(predicted.min())), top),
        )
    axes[0][0].set_ylabel("surrogate f (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _train_variant(
    config: InjectorTraining,
    epochs: int,
    target: float,
    x: torch.Tensor,
    y: torch.Tensor,
    x_test: torch.Tensor,
    y_test: torch.Tensor,
    study: tuple[torch.Tensor, torch.Tensor],
    bar: tqdm,
) -> tuple[VariantRow, SurrogateModel, FitConfig]:
    """All restarts of one variant; returns its table row and the restart whose r on the study box
    (`study`: settings and the full model's f there) is closest to `target`."""
    runs, scores = [], []  # scores: VariantRow.restarts
    for restart in range(config.variant_restarts):
        seed = config.seed * 10_000 + 100 * epochs + restart
        model = new_surrogate(y, seed=seed)
        variant_fit = FitConfig(
            epochs=epochs,
            batch_size=config.variant_batch_size,
            lr=config.variant_lr,
            lr_final=config.variant_lr,
            warmup_steps=config.variant_warmup_steps,
            seed=seed,
        )
        fit(model, x[: config.variant_samples], y[: config.variant_samples], variant_fit, progress=False)
        runs.append((model, variant_fit))
        f = accuracy(model, x_test, y_test)["f"]
        with torch.no_grad():
            f_study = objective_mm(model(study[0]))  # in eval mode: accuracy() set it
        r, err, study_r, study_err = f["r"], f["mae"], pearson(f_study, study[1]), mae(f_study, study[1])
        if r is None or err is None or study_r is None or study_err is None:
            raise FloatingPointError(f"the {epochs}-epoch variant (restart {restart}) predicts a constant f")
        scores.append({"r": r, "mae": err, "study_r": study_r, "study_mae": study_err})
        bar.update()
    stats = {key: spread([s[key] for s in scores]) for key in ("r", "mae", "study_r", "study_mae")}
    shipped = min(range(len(scores)), key=lambda i: abs(scores[i]["study_r"] - target))
    row = VariantRow(
        epochs=epochs,
        r_mean=stats["r"][0],
        r_std=stats["r"][1],
        mae_mean=stats["mae"][0],
        mae_std=stats["mae"][1],
        study_r_mean=stats["study_r"][0],
        study_r_std=stats["study_r"][1],
        study_mae_mean=stats["study_mae"][0],
        study_mae_std=stats["study_mae"][1],
        restarts=scores,
        shipped_restart=shipped,
    )
    return row, *runs[shipped]


def _metadata(config: InjectorTraining, fit_config: FitConfig, acc: dict) -> dict:
    return {
        "trained_by": "heron train injector",
        "simulator": "models.injector.InjectorSimulator",
        "training": config.model_dump(mode="json"),
        "fit": fit_config.model_dump(mode="json"),
        "accuracy_held_out": acc,
    }
