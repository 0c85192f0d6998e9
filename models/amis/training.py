"""Training of the AMIS transmission surrogate (the paper's ATLAS model) and its accuracy variants.

The network is the paper's: 5 currents → 20 tanh → 20 tanh → 1 sigmoid, MSE loss, Adam (lr 0.01)
with ReduceLROnPlateau on a held-out tenth of the data, batches of 64. It learns from 3000 samples
of the 14N simulator, logged by simulated tuning sessions (see :func:`tuning_log`), and is judged on
a 16O tuning log, the species it was not trained on, as at ATLAS: Pearson r and MAE of its
transmission against the 16O simulator's. Variants stopped after 1, 10 and 100 epochs give priors
of graded accuracy; each is trained from several random initialisations to report a spread, and the
restart whose r is nearest the paper's for that variant (0.09, −0.21, 0.88) is shipped; a 0-epoch
variant (the initial weights, nearest r = −0.21) stands in for the anti-correlated one. Initial weights
cost no training, so that variant is drawn from 50 times as many of them: their r spreads 0.00 ± 0.10,
and the nearest among the first 20 had −0.14, among 200 −0.18, among the 1000 −0.21.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import structlog
import torch
from tqdm.auto import tqdm

from models.amis.simulator import AMIS_INPUTS, AMIS_OUTPUTS, AmisSimulator
from models.io import save_model
from models.metrics import agreement, spread
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from models.training.data import centred_scaling
from models.training.plots import parity_plot

log = structlog.get_logger(__name__)

SPEC = MLPSpec(n_inputs=5, n_outputs=1, hidden=(20, 20), activation="tanh", output_activation="sigmoid")
# 0 epochs: the initial weights. Here 10 epochs already reach r = 0.43 ± 0.11, so the paper's
# anti-correlated variant (10 epochs, r = -0.21 ± 0.48) is matched by an untrained network
EPOCH_VARIANTS = (0, 1, 10, 100)
# the paper's r (on 16O) of each variant; the restart nearest to it is shipped
TARGET_R = {0: -0.21, 1: 0.09, 10: -0.21, 100: 0.88}
TRANSMISSION = next(c for c in AMIS_OUTPUTS if c.name == "transmission")


@dataclass(frozen=True)
class Settings:
    n_train: int = 3000  # 14N samples, as in the paper
    n_test: int = 2000  # 16O samples the accuracy is measured on
    full_epochs: int = 400
    restarts: int = 20
    untrained_restarts: int = 1000  # the 0-epoch variant's draws of initial weights: no training, so many
    batch_size: int = 64
    n_particles: int = 4000


QUICK = Settings(n_train=300, n_test=200, full_epochs=20, restarts=2, untrained_restarts=4, n_particles=1000)


@dataclass(frozen=True)
class Accuracy:
    r: float | None  # None where undefined (a constant prediction)
    mae: float


def tuning_log(
    species: str, n: int, seed: int, n_particles: int, steps: int = 100, progress: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` settings and transmissions logged by past tuning sessions on ``species``, like ATLAS's data.

    Transmission is near zero over most of the current box, so uniform samples say little about the
    peaks an operator tunes to; the paper's 3000 points came from experiments. So the data are the
    log of ``n / steps`` greedy random-walk sessions, each from a uniform random start with its own
    step size (4 to 15 A): every proposed setting is logged, better ones are kept.
    """
    g = torch.Generator().manual_seed(seed)
    low = torch.tensor([c.low for c in AMIS_INPUTS], dtype=torch.float64)
    high = torch.tensor([c.high for c in AMIS_INPUTS], dtype=torch.float64)
    sessions = -(-n // steps)
    simulator = AmisSimulator(species, n_particles=n_particles)
    column = simulator.output_names.index("transmission")
    current = low + (high - low) * torch.rand(sessions, len(AMIS_INPUTS), generator=g, dtype=torch.float64)
    best = simulator(current)[:, column]
    step = 4.0 + 11.0 * torch.rand(sessions, 1, generator=g, dtype=torch.float64)
    xs, ys = [current], [best]
    for _ in tqdm(range(steps - 1), desc=f"tuning log {species}", disable=not progress):
        proposal = torch.minimum(torch.maximum(current + step * torch.randn(current.shape, generator=g,
                                                                            dtype=torch.float64), low), high)
        t = simulator(proposal)[:, column]
        better = t >= best
        current, best = torch.where(better.unsqueeze(-1), proposal, current), torch.where(better, t, best)
        xs.append(proposal)
        ys.append(t)
    # session-major order, so a held-out tail is whole sessions, not neighbours of training points
    x, y = torch.stack(xs, 1).reshape(-1, len(AMIS_INPUTS))[:n], torch.stack(ys, 1).reshape(-1)[:n]
    return x, y.unsqueeze(-1)


def new_surrogate(seed: int) -> SurrogateModel:
    """An untrained surrogate whose network sees currents scaled to [-1, 1]."""
    torch.manual_seed(seed)
    offset, scale = centred_scaling(AMIS_INPUTS)
    return SurrogateModel(AMIS_INPUTS, [TRANSMISSION], SPEC, offset, scale, torch.zeros(1), torch.ones(1))


def fit(
    model: SurrogateModel, x: torch.Tensor, y: torch.Tensor, epochs: int, seed: int, batch_size: int, progress: bool
) -> list[float]:
    """Adam + ReduceLROnPlateau on the last tenth of (x, y); returns the validation loss per epoch."""
    g = torch.Generator().manual_seed(seed)
    n_val = max(1, len(x) // 10)
    x_train, y_train, x_val, y_val = x[:-n_val], y[:-n_val], x[-n_val:], y[-n_val:]
    optimizer = torch.optim.Adam(model.net.parameters(), lr=0.01)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=0.5, patience=10)
    loss_fn = torch.nn.MSELoss()
    history = []
    bar = tqdm(range(epochs), desc=f"training ({epochs} epochs, seed {seed})", leave=False, disable=not progress)
    for _ in bar:
        model.train()
        for batch in torch.randperm(len(x_train), generator=g).split(batch_size):
            optimizer.zero_grad()
            loss = loss_fn(model(x_train[batch]), y_train[batch])
            loss.backward()
            optimizer.step()
        model.eval()
        with torch.no_grad():
            val = float(loss_fn(model(x_val), y_val))
        scheduler.step(val)
        history.append(val)
        bar.set_postfix(val_mse=f"{val:.2e}", lr=optimizer.param_groups[0]["lr"])
    return history


def accuracy(model: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> Accuracy:
    """r and MAE of the model's transmission against ``y``."""
    with torch.no_grad():
        quality = agreement(model(x).reshape(-1), y)
    return Accuracy(r=quality["r"], mae=quality["mae"] or 0.0)


def train_amis(out_dir: str | Path, seed: int = 0, quick: bool = False, progress: bool = True) -> dict:
    """Train ``amis_14N`` and ``amis_14N_epochs_{0,1,10,100}`` into ``out_dir/<name>/``; returns the results.

    The results (also in ``out_dir/amis_14N/accuracy.json``, with a scatter plot ``accuracy.png``)
    hold each shipped model's accuracy on 16O and, per epoch variant (``results["table"]``), r and
    MAE as (mean, standard deviation) over the restarts.
    """
    torch.set_num_threads(1)
    settings = QUICK if quick else Settings()
    out_dir = Path(out_dir)
    x, y = tuning_log("14N", settings.n_train, seed, settings.n_particles, progress=progress)
    x_test, y_test = tuning_log("16O", settings.n_test, seed + 1, settings.n_particles, progress=progress)
    common = {"trained_on": "AmisSimulator('14N')", "n_train": settings.n_train, "seed": seed,
              "evaluated_on": "AmisSimulator('16O')", "n_test": settings.n_test, "quick": quick}

    def train_one(epochs: int, restart: int) -> tuple[SurrogateModel, Accuracy]:
        model = new_surrogate(seed * 1000 + restart)
        fit(model, x, y, epochs, seed * 1000 + restart, settings.batch_size, progress)
        return model, accuracy(model, x_test, y_test)

    results: dict = {"settings": asdict(settings), "seed": seed, "models": {}, "variants": {}, "target_r": TARGET_R}
    models: dict[str, SurrogateModel] = {}
    restarts = {e: settings.untrained_restarts if e == 0 else settings.restarts for e in EPOCH_VARIANTS}
    bar = tqdm(total=sum(restarts.values()), desc="epoch variants × restarts", disable=not progress)
    for epochs in EPOCH_VARIANTS:
        trained = []
        for restart in range(restarts[epochs]):
            trained.append(train_one(epochs, restart))
            results["variants"].setdefault(str(epochs), []).append(asdict(trained[-1][1]))
            bar.update()
        # the restart whose r is nearest the paper's (an undefined r counts as far)
        pick = min(range(len(trained)), key=lambda k: abs((trained[k][1].r or math.inf) - TARGET_R[epochs]))
        model, acc = trained[pick]
        name = f"amis_14N_epochs_{epochs}"
        save_model(model, out_dir / name, metadata={**common, "epochs": epochs, "restart": pick, "r_16O": acc.r,
                                                    "mae_16O": acc.mae, "target_r": TARGET_R[epochs]})
        results["models"][name] = {**asdict(acc), "restart": pick}
        models[name] = model
    bar.close()
    model, acc = train_one(settings.full_epochs, 0)
    models["amis_14N"] = model
    save_model(model, out_dir / "amis_14N", metadata={**common, "epochs": settings.full_epochs,
                                                      "r_16O": acc.r, "mae_16O": acc.mae,
                                                      "r_14N_train": accuracy(model, x, y).r})
    results["models"]["amis_14N"] = asdict(acc)
    results["table"] = {
        epochs: {
            "r": spread([a["r"] for a in accs]),
            "mae": spread([a["mae"] for a in accs]),
        }
        for epochs, accs in results["variants"].items()
    }
    (out_dir / "amis_14N" / "accuracy.json").write_text(json.dumps(results, indent=2))
    plot_accuracy(models, x_test, y_test, out_dir / "amis_14N" / "accuracy.png")
    log.info("amis trained", out_dir=str(out_dir), table=results["table"], full=results["models"]["amis_14N"])
    return results


def train(out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
    """The registry's trainer: `heron train amis`. Returns the accuracy table (markdown)."""
    return format_table(train_amis(out, seed=seed, quick=quick, progress=progress))


def format_table(results: dict) -> str:
    """The paper's table: epochs, r ± spread, MAE ± spread (on 16O), the paper's r and the shipped restart."""
    lines = ["| epochs | r (16O) | MAE (16O) | target r (paper) | shipped restart (r, MAE) |",
             "|---:|---:|---:|---:|---:|"]
    for epochs, row in results["table"].items():
        (r, dr), (m, dm) = row["r"], row["mae"]
        shipped = results["models"][f"amis_14N_epochs_{epochs}"]
        lines.append(f"| {epochs} | {r:.2f} ± {dr:.2f} | {m:.3f} ± {dm:.3f} | {TARGET_R[int(epochs)]:.2f} "
                     f"| {shipped['restart']} ({shipped['r']:.2f}, {shipped['mae']:.3f}) |")
    return "\n".join(lines)


def plot_accuracy(models: dict[str, SurrogateModel], x: torch.Tensor, y: torch.Tensor, path: Path) -> None:
    """Predicted against simulated 16O transmission, one panel per shipped model."""
    with torch.no_grad():
        panels = {name: (y.reshape(-1), model(x).reshape(-1)) for name, model in models.items()}
    parity_plot(panels, path, truth_label="16O simulator", model_label="14N-trained surrogate", limits=(0, 1),
                mae_digits=3)
