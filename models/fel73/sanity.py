"""Sanity figures of the fel73 machine: design, random settings, gradient ascent, timing; two PNGs.

    python -m models.fel73.sanity [--samples 10000] [--out models/fel73/figures]

Everything printed is what README.md quotes. Runs on one thread (torch.set_num_threads(1)).
"""

from __future__ import annotations

import argparse
import copy
import math
import time
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from tqdm import tqdm

from models.fel73.channels import PULSE_ENERGY, RANGE_FRACTION
from models.fel73.lattice import build_lattice, entrance_beam
from models.fel73.simulator import Fel73Simulator
from models.fel73.transport import cheetah_covariance

LASING_THRESHOLD_MJ = 0.1


def bounds(sim: Fel73Simulator) -> tuple[torch.Tensor, torch.Tensor]:
    return (torch.tensor([c.low for c in sim.inputs], dtype=torch.float64),
            torch.tensor([c.high for c in sim.inputs], dtype=torch.float64))


def uniform(sim: Fel73Simulator, n: int, seed: int) -> torch.Tensor:
    low, high = bounds(sim)
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(n, len(sim.inputs), generator=g, dtype=torch.float64)


def ascend(sim: Fel73Simulator, start: torch.Tensor, steps: int, lr: float = 0.02) -> torch.Tensor:
    """Adam on log pulse energy (it spans 20 decades) in unit-cube coordinates, clamped to the ranges;
    ``[B, 73]`` → the best pulse energy seen ``[B]``."""
    low, high = bounds(sim)
    u = ((start - low) / (high - low)).clone().requires_grad_(True)
    optimizer = torch.optim.Adam([u], lr=lr)
    best = torch.full((start.shape[0],), -1.0, dtype=torch.float64)
    for _ in tqdm(range(steps), desc="gradient ascent", leave=False):
        optimizer.zero_grad()
        energy = sim(low + (high - low) * u)[:, 0]
        best = torch.maximum(best, energy.detach())
        (-energy.log().sum()).backward()
        optimizer.step()
        with torch.no_grad():
            u.clamp_(0.0, 1.0)
    return best


def timing(sim: Fel73Simulator, x: torch.Tensor, repeats: int = 5) -> dict[str, float]:
    def best_of(fn: Callable[[], object]) -> float:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return min(times)

    elements, _, quads = build_lattice()
    beam = entrance_beam()

    def forward_backward() -> None:
        xg = x.clone().requires_grad_(True)
        sim(xg)[:, 0].sum().backward()

    with torch.no_grad():
        forward = best_of(lambda: sim(x))
        reference = best_of(lambda: cheetah_covariance(elements, quads, sim.transport, beam, x))
    return {"forward": forward, "forward+backward": best_of(forward_backward), "cheetah Segment.track": reference}


def plot_optics(sim: Fel73Simulator, path: Path) -> None:
    """β along the line at the design, element by element with Cheetah."""
    elements, _, quads = build_lattice()
    names = [q.name for q in quads]
    k = sim.transport.k1(sim.defaults())
    beam = entrance_beam()
    s, bx, by = [0.0], [float(beam.beta_x)], [float(beam.beta_y)]
    for element in copy.deepcopy(elements):
        if element.metadata.get("pv") in names:
            element.k1 = k[names.index(element.metadata["pv"])]
        beam = element.track(beam)
        s.append(s[-1] + float(element.length))
        bx.append(float(beam.beta_x))
        by.append(float(beam.beta_y))
    fig, ax = plt.subplots(figsize=(11, 4))
    ax.plot(s, bx, label="β_x")
    ax.plot(s, by, label="β_y")
    starts: dict[str, float] = {}
    pos = 0.0
    for element, section in zip(elements, build_lattice()[1]):
        starts.setdefault(section, pos)
        pos += float(element.length)
    top = ax.get_ylim()[1]
    for i, (section, x) in enumerate(starts.items()):
        ax.axvline(x, color="grey", lw=0.5)
        ax.text(x + 2, top * (0.97 - 0.06 * (i % 4)), section, fontsize=8, va="top")
    ax.set_xlabel("s from the injector exit (m)")
    ax.set_ylabel("β (m)")
    ax.set_title("fel73 design optics (Cheetah ParameterBeam, element by element)")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_random(energy: torch.Tensor, design: float, ascended: float, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.hist(energy.clamp_min(1e-12).log10().numpy(), bins=80, color="tab:blue")
    ax.axvline(math.log10(design), color="k", label=f"design {design:.3f} mJ")
    ax.axvline(math.log10(ascended), color="tab:red", ls="--", label=f"gradient ascent {ascended:.3f} mJ")
    ax.axvline(math.log10(LASING_THRESHOLD_MJ), color="grey", ls=":", label="lasing threshold")
    ax.set_xlabel("log10 pulse energy (mJ), clipped at 1e-12")
    ax.set_ylabel("settings")
    ax.set_title(f"{len(energy)} uniform random settings within design ± {RANGE_FRACTION:.0%}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("figures"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    sim = Fel73Simulator()

    print("design:", {c.name: round(c.default, 4) for c in sim.outputs})
    print(f"undulator: matched beta0 {sim.optics.beta0}, mean beta {sim.optics.beta_mean}, "
          f"phase advance per cell {sim.optics.phase_advance_deg} deg")

    x = uniform(sim, args.samples, args.seed)
    with torch.no_grad():
        y = torch.cat([sim(part) for part in tqdm(x.split(1000), desc="random settings", leave=False)])
    energy = y[:, 0]
    for threshold in (0.01, LASING_THRESHOLD_MJ, 1.0):
        print(f"fraction with pulse energy > {threshold} mJ: {float((energy > threshold).double().mean()):.4f}")
    q = torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9, 0.99], dtype=torch.float64)
    print("pulse energy quantiles (10, 25, 50, 75, 90, 99 %), mJ:",
          [f"{v:.3g}" for v in torch.quantile(energy, q).tolist()])
    print(f"best random: {float(energy.max()):.4f} mJ; median Bmag x, y: {float(y[:, 3].median()):.3g}, "
          f"{float(y[:, 4].median()):.3g}; transmission < 0.99 in {float((y[:, 8] < 0.99).double().mean()):.4f}")

    design = sim.defaults()
    g = torch.Generator().manual_seed(args.seed)
    for fraction in (0.05, 0.1, 0.15, 0.2, 0.3):  # what other ranges would give
        x_f = design * (1 + fraction * (2 * torch.rand(2000, len(design), generator=g, dtype=torch.float64) - 1))
        with torch.no_grad():
            e_f = sim(x_f)[:, 0]
        print(f"ranges design ± {fraction:.0%}: {float((e_f > LASING_THRESHOLD_MJ).double().mean()):.3f} lase, "
              f"median {float(e_f.median()):.3g} mJ (2000 settings)")

    best_design = float(ascend(sim, sim.defaults()[None], args.steps)[0])
    starts = x[torch.argsort(energy)[: 8]]  # the 8 worst random settings
    best_random = ascend(sim, starts, args.steps)
    print(f"gradient ascent ({args.steps} Adam steps) from the design: {best_design:.4f} mJ "
          f"(design {sim.outputs[0].default:.4f} mJ)")
    print(f"gradient ascent from the 8 worst random settings: {[round(v, 3) for v in best_random.tolist()]} mJ")

    for batch in (1000, 4):  # a data set's batches; an optimizer's line search
        times = timing(sim, x[:batch])
        print(f"time for a batch of {batch} settings, 1 thread:", {k: f"{v * 1e3:.1f} ms" for k, v in times.items()})

    plot_optics(sim, args.out / "optics.png")
    plot_random(energy, sim.outputs[0].default, best_design, args.out / "random_settings.png")
    print(f"wrote {args.out / 'optics.png'} and {args.out / 'random_settings.png'}; objective {PULSE_ENERGY}")


if __name__ == "__main__":
    main()
