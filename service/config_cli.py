"""`heron config check | import | export`: check a run config; run configs from and to Xopt VOCS and
Badger routines.

`check` validates a run config and loads its prior model under the daemon's trust rules, without
touching a machine; it prints one line per problem, by field, and exits 1 if there is any.
`import` asks on a terminal for what the file lacks (Enter takes the default shown); with a map
file, flags, or no terminal, it takes the stated defaults and prints each one. The YAML goes to
--out or stdout; assumptions go to stderr and, as comments, into the written file.
`export` writes a VOCS, an Xopt config or a Badger routine, and with --map-out the map that imports it
back to the same config; without the map it refuses (exit 1) when the file alone would lose a field,
unless --lossy. Relative model paths are rewritten for the folder of the file that holds them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.config import RunConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `check`, `import` and `export` actions and their flags."""
    sub = parser.add_subparsers(dest="action", required=True)
    chk = sub.add_parser("check", help="validate a run config and its prior model; touches no machine")
    chk.add_argument("files", nargs="+", metavar="FILE", help="run config YAML files")
    chk.add_argument("--trusted-models", action="append", metavar="DIR", type=Path,
                     help="as `heron serve --trusted-models`: where a pickled prior model may lie "
                          "(default $HERON_TRUSTED_MODELS)")
    imp = sub.add_parser("import", help="a run config from an Xopt VOCS / Xopt config or a Badger routine")
    imp.add_argument("file", help="YAML or JSON file")
    imp.add_argument(
        "--format",
        choices=["vocs", "badger", "auto"],
        default="auto",
        help="vocs: an Xopt VOCS or Xopt config; badger: a routine; auto (default): from the shape",
    )
    imp.add_argument("--map", help="YAML map: PVs, readbacks, units, tolerances, max travel, run-config fields")
    imp.add_argument("--out", help="run config to write (default: stdout)")
    imp.add_argument("--objective", help="which objective, when the file has several")
    imp.add_argument(
        "--max-travel", type=float, help="largest change per write as a fraction of each range (default 0.1)"
    )
    imp.add_argument("--name", help="the run config's name (default: the routine's name, else the file's stem)")
    imp.add_argument("--no-input", action="store_true", help="never prompt, even on a terminal")
    exp = sub.add_parser("export", help="an Xopt VOCS, a whole Xopt config or a Badger routine from a run config")
    exp.add_argument("config", help="run config YAML")
    exp.add_argument(
        "--format",
        choices=["vocs", "xopt", "badger"],
        default="vocs",
        help="vocs (default): the VOCS alone; xopt: an Xopt 3 config (generator, VOCS, stopping condition); "
             "badger: a routine for Badger 1.x",
    )
    exp.add_argument("--evaluator", metavar="MODULE.FUNCTION",
                     help="xopt: the evaluator function the Xopt config names (Heron's export has none of its own)")
    exp.add_argument("--environment", metavar="NAME", help="badger: the Badger environment plugin the routine runs in")
    exp.add_argument("--out", help="file to write (default: stdout)")
    exp.add_argument("--map-out", help="also write the map that imports the file back to this very config")
    exp.add_argument("--lossy", action="store_true",
                     help="write the file even though, without --map-out, it cannot hold the whole config")


def _terminal_ask(question: str, default: str | None) -> str:
    shown = "" if default is None else f" [{default}]"
    while True:
        try:
            answer = input(f"{question}{shown}: ")
        except EOFError:
            return ""
        if answer.strip() or default is not None:
            return answer
        print("  (required)", file=sys.stderr)


def _read(path: str) -> Any:
    from service.config import read_yaml
    from service.errors import ConfigError
    from service.interchange import InterchangeError

    try:
        return read_yaml(Path(path))
    except ConfigError as err:
        raise InterchangeError(f"cannot read {path}: {err}") from None


def _comment(text: str) -> str:
    """One YAML comment line, whatever `text` holds: a line break in it would start a key."""
    return "# " + "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _write(text: str, out: str | None, what: str = "") -> None:
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        print(f"{what}→ {out}", file=sys.stderr)
    else:
        sys.stdout.write(text)


def _notes(notes: list[str]) -> None:
    for n in notes:
        print(f"note: {n}", file=sys.stderr)


def _import(args: argparse.Namespace) -> int:
    import yaml

    from service.interchange import (
        InterchangeError,
        badger_to_config,
        detect_format,
        load_mapping,
        rebase_paths,
        vocs_to_config,
    )

    data = _read(args.file)
    try:
        fmt = detect_format(data) if args.format == "auto" else args.format
    except InterchangeError as err:
        raise InterchangeError(f"{args.file}: {err}") from None
    raw_map: dict[str, Any] = dict(_read(args.map) or {}) if args.map else {}
    if args.objective:
        raw_map["objective"] = {**(raw_map.get("objective") or {}), "name": args.objective}
    if args.max_travel is not None:
        raw_map["max_travel"] = args.max_travel
    if args.name:
        raw_map["name"] = args.name
    prior = (raw_map.get("config") or {}).get("prior")
    if args.map and isinstance(prior, dict):  # its files: given from the map's folder, written from the config's
        target = Path(args.out).parent if args.out else Path(".")
        raw_map["config"] = {**raw_map["config"], "prior": rebase_paths(prior, Path(args.map).parent, target)}
    mapping = load_mapping(raw_map)
    ask = _terminal_ask if sys.stdin.isatty() and not args.no_input else None
    notes: list[str] = []
    convert = vocs_to_config if fmt == "vocs" else badger_to_config
    try:
        config = convert(data, mapping, ask=ask, notes=notes)
    except InterchangeError as err:
        raise InterchangeError(f"{args.file}: {err}") from None
    config["name"] = config["name"] or Path(args.file).stem
    _notes(notes)
    header = [_comment(f"imported by `heron config import` from {Path(args.file).name} "
                       f"({'Xopt' if fmt == 'vocs' else 'Badger'})")]
    header += [_comment(f"note: {n}") for n in notes]
    _write("\n".join(header) + "\n" + yaml.safe_dump(config, sort_keys=False, allow_unicode=True), args.out)
    return 0


def _export(args: argparse.Namespace) -> int:
    import yaml

    from service.interchange import (
        InterchangeError,
        config_to_badger,
        config_to_mapping,
        config_to_vocs,
        config_to_xopt,
        rebase_paths,
        round_trip,
        summary,
    )

    needed = {"xopt": ("evaluator", "--evaluator MODULE.FUNCTION"), "badger": ("environment", "--environment NAME")}
    if args.format in needed and not getattr(args, needed[args.format][0]):
        raise InterchangeError(f"--format {args.format} needs {needed[args.format][1]}")
    source = Path(args.config)
    config = _read(args.config)
    if isinstance(config, dict):
        config.setdefault("name", source.stem)
    notes: list[str] = []
    try:
        exported = (
            config_to_xopt(config, args.evaluator, notes) if args.format == "xopt"
            else config_to_badger(config, args.environment, notes) if args.format == "badger"
            else config_to_vocs(config, notes)
        )
        mapping = config_to_mapping(config)
        # the round trip with the map is the identity, or the export is refused (it would be a bug)
        changed = round_trip(config, exported, args.format, mapping)
        if changed:
            raise InterchangeError("the map does not restore this config: " + "; ".join(map(str, changed)))
        lost = round_trip(config, exported, args.format)
    except InterchangeError as err:
        raise InterchangeError(f"{args.config}: {err}") from None
    if lost and not args.map_out and not args.lossy:
        print(f"heron config export: {args.config}: a {args.format} file alone cannot hold {summary(lost)}; "
              "write the map beside it (--map-out FILE), or pass --lossy", file=sys.stderr)
        return 1
    _notes(notes)
    _write(yaml.safe_dump(exported, sort_keys=False, allow_unicode=True, default_flow_style=None), args.out)
    if args.map_out:
        if "prior" in mapping["config"]:  # its files, relative to the map's folder
            mapping["config"]["prior"] = rebase_paths(mapping["config"]["prior"], source.parent,
                                                      Path(args.map_out).parent)
        _write(yaml.safe_dump(mapping, sort_keys=False, allow_unicode=True), args.map_out, "map ")
    elif lost:
        print(f"lost (--lossy): {summary(lost)}", file=sys.stderr)
    return 0


def _check(args: argparse.Namespace) -> int:
    """Check each file; 1 if any has a problem."""
    from service.daemon.cli import trusted_model_folders

    trusted = trusted_model_folders(args.trusted_models)
    return max(_check_file(Path(name), trusted) for name in args.files)


def _check_file(path: Path, trusted: Sequence[Path]) -> int:
    from pydantic import ValidationError

    from service.config import RunConfig, read_yaml
    from service.errors import ConfigError

    problems: list[str] = []
    try:
        data = read_yaml(path)
    except ConfigError as err:
        return _report(path, [f"config: {err}"])
    if not isinstance(data, dict):
        return _report(path, [f"config: expected a mapping of fields, got {type(data).__name__}"])
    data.setdefault("name", path.stem)
    try:
        RunConfig.model_validate(data)
    except ValidationError as err:
        for e in err.errors():
            where = ".".join(str(p) for p in e["loc"]) or "config"
            problems.append(f"{where}: {e['msg'].removeprefix('Value error, ')}")
        return _report(path, problems)
    cfg = RunConfig.from_yaml(path)  # the same, with its source: prior paths are relative to it
    try:
        notes = _check_prior(cfg, trusted)
    except ConfigError as err:
        return _report(path, [str(err)])
    return _report(path, [], notes)


def _check_prior(cfg: RunConfig, trusted: Sequence[Path]) -> list[str]:
    """Load the prior as the daemon would and evaluate it once; returns notes (not problems)."""
    import math

    import torch

    from service.daemon import wiring
    from service.errors import ConfigError

    model = wiring.load_prior_model(cfg, trusted)
    if model is None:
        return ["prior: constant"]
    try:
        prior = wiring.objective_prior(cfg, model)
    except ValueError as err:
        raise ConfigError(f"prior: {err}") from None
    centre = [(v.low + v.high) / 2 for v in cfg.variables]
    with torch.no_grad():
        value = float(prior(torch.tensor([centre], dtype=torch.float64)))
    if not math.isfinite(value):
        raise ConfigError(f"prior: the objective of the prior model at the box's centre is {value}")
    inputs = {c.name: c for c in model.inputs}
    notes = [f"prior: {cfg.prior.model} ({type(model).__name__}, {len(model.inputs)} inputs, "
             f"{len(model.outputs)} outputs); objective at the box's centre {value:.6g}"]
    for i, v in enumerate(cfg.variables):
        c = inputs[v.name]
        if c.read_only:
            notes.append(f"warning: variables.{i} ({v.name}): the prior model's input is read-only (fixed at "
                         f"{c.default:g}); the prior is evaluated away from it")
        elif v.low < c.low or v.high > c.high:
            notes.append(f"warning: variables.{i} ({v.name}): bounds [{v.low:g}, {v.high:g}] leave the prior "
                         f"model's range [{c.low:g}, {c.high:g}]; the prior extrapolates there")
    return notes


def _report(path: Path, problems: list[str], notes: Sequence[str] = ()) -> int:
    for line in problems:
        print(f"{path}: {line}")
    for line in notes:
        print(f"{path}: {line}")
    if not problems:
        print(f"{path}: ok (no machine was contacted; its drive limits are checked at START)")
    return 1 if problems else 0


ACTIONS: dict[str, Callable[[argparse.Namespace], int]] = {"check": _check, "import": _import, "export": _export}


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; an InterchangeError is one line on stderr and exit status 2."""
    from service.interchange import InterchangeError

    try:
        return ACTIONS[args.action](args)
    except InterchangeError as err:
        print(f"heron config {args.action}: {err}", file=sys.stderr)
        return 2
