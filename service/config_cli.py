"""`heron config import | export`: run configs from and to Xopt VOCS and Badger routines.

`import` asks on a terminal for what the file lacks (Enter takes the default shown); with a map
file, flags, or no terminal, it takes the stated defaults and prints each one. The YAML goes to
--out or stdout; assumptions go to stderr and, as comments, into the written file.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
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
    exp = sub.add_parser("export", help="an Xopt VOCS from a run config")
    exp.add_argument("config", help="run config YAML")
    exp.add_argument("--out", help="VOCS YAML to write (default: stdout)")
    exp.add_argument("--map-out", help="also write the map that imports the VOCS back to this config")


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
    import yaml

    from service.interchange import InterchangeError

    try:
        return yaml.safe_load(Path(path).read_text())  # YAML is a superset of JSON: both read here
    except (OSError, yaml.YAMLError) as err:
        raise InterchangeError(f"cannot read {path}: {err}") from None


def _write(text: str, out: str | None) -> None:
    if out:
        Path(out).write_text(text)
        print(f"→ {out}", file=sys.stderr)
    else:
        sys.stdout.write(text)


def _notes(notes: list[str]) -> None:
    for n in notes:
        print(f"note: {n}", file=sys.stderr)


def _import(args: argparse.Namespace) -> int:
    import yaml

    from service.interchange import InterchangeError, badger_to_config, detect_format, load_mapping, vocs_to_config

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
    header = [
        f"# imported by `heron config import` from {Path(args.file).name} ({'Xopt' if fmt == 'vocs' else 'Badger'})"
    ]
    header += [f"# note: {n}" for n in notes]
    _write("\n".join(header) + "\n" + yaml.safe_dump(config, sort_keys=False, allow_unicode=True), args.out)
    return 0


def _export(args: argparse.Namespace) -> int:
    import yaml

    from service.interchange import InterchangeError, config_to_mapping, config_to_vocs

    config = _read(args.config)
    if isinstance(config, dict):
        config.setdefault("name", Path(args.config).stem)
    notes: list[str] = []
    try:
        vocs = config_to_vocs(config, notes)
    except InterchangeError as err:
        raise InterchangeError(f"{args.config}: {err}") from None
    _notes(notes)
    _write(yaml.safe_dump(vocs, sort_keys=False, allow_unicode=True, default_flow_style=None), args.out)
    if args.map_out:
        Path(args.map_out).write_text(yaml.safe_dump(config_to_mapping(config), sort_keys=False, allow_unicode=True))
        print(f"map → {args.map_out}", file=sys.stderr)
    return 0


ACTIONS: dict[str, Callable[[argparse.Namespace], int]] = {"import": _import, "export": _export}


def run(args: argparse.Namespace) -> int:
    from service.interchange import InterchangeError

    try:
        return ACTIONS[args.action](args)
    except InterchangeError as err:
        print(f"heron config {args.action}: {err}", file=sys.stderr)
        return 2
