"""`heron models`: the shipped models, their export for lume-torch, and their channel definitions.

    heron models list
    heron models export injector out/             # Heron's own format (state dicts), a copy
    heron models export injector out/ --lume-torch   # a folder lume_torch.models.TorchModel loads
    heron models update-channels injector injector_fair --machine injector

`update-channels` writes copies of shipped models with their variables (ranges, defaults, units) rewritten from their
machine's current channel definitions, leaving the weights as they are: how the shipped injector
models got the corrected QE01 range.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="the shipped models: inputs, outputs, precision")
    exp = sub.add_parser("export", help="write a model into a folder, in Heron's format or lume-torch's")
    exp.add_argument("model", help="a shipped model's name or a Heron model YAML")
    exp.add_argument("directory", type=Path, help="folder to write model.yaml and its files into")
    exp.add_argument("--lume-torch", action="store_true",
                     help="lume-torch's own format (TorchScript network, pickled transformers), for tools "
                          "built on lume-torch; Heron itself loads it back only as a trusted model")
    upd = sub.add_parser("update-channels", help="rewrite shipped models' variables from their machine's channels")
    upd.add_argument("models", nargs="+", help="shipped model names")
    upd.add_argument("--machine", required=True, help="the registry machine whose simulator defines the channels")
    upd.add_argument("--species", help="the machine's species, if it has several")
    upd.add_argument("--out", type=Path, default=Path("heron-models"),
                     help="where the updated copies go, one folder per model (default ./heron-models; the shipped "
                          "models stay as they are unless this names models/shipped in a checkout)")


def _path(name: str) -> Path:
    """A shipped model's YAML, else `name` as a path."""
    from models.io import is_shipped, shipped_path

    return shipped_path(name) if is_shipped(name) else Path(name)


def _list(args: argparse.Namespace) -> int:
    import yaml

    from models.io import shipped_names, shipped_path

    for name in shipped_names():
        config = yaml.safe_load(shipped_path(name).read_text())
        n_in, n_out = len(config["input_variables"]), len(config["output_variables"])
        print(f"{name:<24} {n_in:>3} inputs {n_out:>2} outputs  {config.get('precision', 'double')}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from models.io import export_lume_torch, load_model, read_metadata, save_model
    from models.surrogate import SurrogateModel

    source = _path(args.model)
    model = load_model(source)
    if not isinstance(model, SurrogateModel):
        raise TypeError(f"{args.model} is a {type(model).__name__}; only Heron's own models are exported")
    if args.lume_torch:
        path = export_lume_torch(model, args.directory)
    else:
        path = save_model(model, args.directory, metadata=read_metadata(source))
    print(path)
    return 0


def _update_channels(args: argparse.Namespace) -> int:
    from models.io import shipped_path, update_variables
    from models.registry import machine

    simulator = machine(args.machine).simulate(args.species)
    channels = [*simulator.inputs, *simulator.outputs]
    for name in args.models:
        print(update_variables(shipped_path(name), channels, args.out / name))
    return 0


ACTIONS = {"list": _list, "export": _export, "update-channels": _update_channels}


def run(args: argparse.Namespace) -> int:
    try:
        return ACTIONS[args.action](args)
    except (ValueError, KeyError, OSError, TypeError) as err:  # a bad name, file or model: one line, no traceback
        print(f"heron models {args.action}: {err.args[0] if err.args else err}", file=sys.stderr)
        return 2
