"""What the speed benchmarks share: the shipped run configs, the priors they compare, the box's load.

Priors, as a run would build them (service.daemon.wiring):

- ``constant``: no prior model;
- ``shipped``: the shipped injector surrogate (float32 network, float64 affine transforms) through
  ObjectivePrior and the objective's expression;
- ``foreign``: the same network as another lab would hand it over, a lume-torch TorchModel (float32,
  botorch AffineInputTransform input and output transformers) dumped with lume-torch's own ``dump`` and
  loaded with ``models.io.load_model(trust=True)``. It is built with lume-torch's API here because
  ``models.io.export_lume_torch`` refuses the shipped model (a default outside its range; issue 10).
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks.output import default
from service.config import RunConfig
from service.site_files import example_config

ROOT = Path(__file__).resolve().parents[2]
RESULTS = default("speed")
PRIORS = ("constant", "shipped", "foreign")


def config(d: int) -> RunConfig:
    return RunConfig.from_yaml(example_config(f"injector_{d}d"))


def prior_model(kind: str, workdir: Path) -> Any:
    """The machine model behind a prior of `kind` (see the module docstring); None for the constant prior."""
    from models.io import load_shipped

    if kind == "constant":
        return None
    if kind == "shipped":
        return load_shipped("injector")
    if kind == "foreign":
        return foreign_injector(workdir)
    raise ValueError(f"prior {kind!r}: one of {PRIORS}")


def foreign_injector(workdir: Path) -> Any:
    """The shipped injector network as a lab's lume-torch model file, loaded as Heron loads one."""
    from botorch.models.transforms.input import AffineInputTransform
    from lume_torch.models import TorchModel

    from models.io import load_model, load_shipped
    from models.nn import build_mlp
    from models.surrogate import SurrogateModel

    shipped = load_shipped("injector")
    assert isinstance(shipped, SurrogateModel)

    def variables(channels) -> dict[str, dict[str, Any]]:
        # lume-torch checks defaults against ranges; one shipped default lies a rounding step outside its range
        return {
            c.name: {"variable_class": "TorchScalarVariable", "default_value": min(max(c.default, c.low), c.high),
                     "value_range": [c.low, c.high], "unit": c.unit}
            for c in channels
        }

    net = build_mlp(shipped.spec)
    net.load_state_dict(shipped.net.state_dict())
    model = TorchModel(
        model=net.float(),
        input_variables=variables(shipped.inputs),
        output_variables=variables(shipped.outputs),
        input_transformers=[AffineInputTransform(
            len(shipped.inputs), coefficient=shipped.input_scale.float(), offset=shipped.input_offset.float())],
        output_transformers=[AffineInputTransform(
            len(shipped.outputs), coefficient=shipped.output_scale.float(), offset=shipped.output_offset.float())],
        precision="single",
    )
    path = workdir / "lume_injector" / "model.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.dump(str(path))
    return load_model(path, trust=True)


def truth(cfg: RunConfig) -> Any:
    """The objective the benchmarks measure: the injector's physics simulator (not the surrogate, so the
    shipped prior is good but not perfect, r ≈ 0.99, as on a real machine), through the config's expression."""
    from models.registry import simulator_of
    from service.daemon import wiring

    return wiring.objective_prior(cfg, simulator_of("sim:injector"))


def measure(cfg: RunConfig, truth: Any) -> Callable[[dict[str, float]], float]:
    """The objective at a setting {name: value}, noise-free, from `truth` (a prior-contract module)."""
    names = [v.name for v in cfg.variables]

    def f(x: dict[str, float]) -> float:
        with torch.no_grad():
            return float(truth(torch.tensor([[x[n] for n in names]], dtype=torch.float64))[0])

    return f


def seeded(cfg: RunConfig, seed: int) -> tuple[RunConfig, list[dict[str, float]]]:
    """The config with run seed `seed` (its initial block's too) and the initial points it gives from
    the middle of the bounds: what every tool of a side-by-side benchmark starts from."""
    cfg = cfg.model_copy(update={"seed": seed, "initial": cfg.initial.model_copy(update={"seed": seed})})
    return cfg, cfg.initial_points({v.name: (v.low + v.high) / 2 for v in cfg.variables})


def uniform_points(cfg: RunConfig, n: int, seed: int) -> torch.Tensor:
    """n points uniform in the free variables' bounds (every variable of these configs is free)."""
    low, high = torch.tensor(cfg.problem.free_bounds(), dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(n, len(low), generator=g, dtype=torch.float64)


def load() -> float:
    """The 1-minute load average: on this 2-core box, above 2 means timings include waiting for a core."""
    return os.getloadavg()[0]


def machine() -> dict[str, Any]:
    """Where and with what: take it when the measurement starts (its commit is the code measured)."""
    from benchmarks.campaign.provenance import git_commit, machine_info

    return {
        "machine": platform.machine(),
        "cpu": machine_info()["cpu"],  # the model name: timings compare only within one kind of CPU
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "commit": git_commit(),
    }


def subplots(*args: Any, **kwargs: Any) -> Any:
    """matplotlib's `subplots` on the file-only Agg backend (benchmarks run on headless boxes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def save_figure(fig: Any, path: Path, title: str | None = None) -> None:
    """`fig` as a PNG at `path`, under `title` if given, and closed."""
    import matplotlib.pyplot as plt

    if title is not None:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save(results: dict[str, Any], out: Path) -> None:
    """The measured results, as JSON: what the figure and table (and a later --replot) are drawn from."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1) + "\n")


def report(results: dict[str, Any], out: Path, plot: Callable[[dict, Path], None],
           table: Callable[[dict], str]) -> None:
    """The figure and the markdown table beside ``out``, and the table on stdout."""
    plot(results, out.with_suffix(".png"))
    text = table(results)
    out.with_suffix(".md").write_text(text)
    print(text)
