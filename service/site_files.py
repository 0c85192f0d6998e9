"""The files Heron ships for a site, inside the package (so a wheel has them): the example run configs
(`share/configs`, also what `heron demo` runs) and the Phoebus operator screen (`share/phoebus`).

`heron init DIR` copies them into DIR (`DIR/configs`, `DIR/phoebus`), to edit for a site and to serve
with `heron serve --configs DIR/configs`. It never overwrites a file unless told to.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

SHARE = Path(__file__).parent / "share"
CONFIGS = SHARE / "configs"
PHOEBUS_SCREEN = SHARE / "phoebus" / "heron.bob"


def example_config(name: str) -> Path:
    """The shipped example run config `name` (e.g. injector_9d)."""
    path = CONFIGS / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in CONFIGS.glob("*.yaml"))
        raise FileNotFoundError(f"no example config {name!r}; shipped: {', '.join(known)}")
    return path


def init(directory: Path, force: bool = False) -> list[Path]:
    """Copy the shipped site files into `directory`; returns what was written. Refuses (FileExistsError,
    nothing written) to replace an existing file unless `force`."""
    sources = sorted(p for p in SHARE.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    targets = [directory / p.relative_to(SHARE) for p in sources]
    existing = [t for t in targets if t.exists()]
    if existing and not force:
        raise FileExistsError(f"{', '.join(map(str, existing))} exist(s); use --force to overwrite")
    for source, target in zip(sources, targets):
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
    return targets


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of `heron init`."""
    parser.add_argument("directory", type=Path, help="where to write configs/ and phoebus/ (created if missing)")
    parser.add_argument("--force", action="store_true", help="overwrite files that exist")


def run(args: argparse.Namespace) -> int:
    """Copy the site files and say what to do next; 2 if one exists (without --force) or cannot be written."""
    try:
        written = init(args.directory, force=args.force)
    except (FileExistsError, OSError) as err:
        print(f"heron init: {err}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    configs = args.directory / "configs"
    print(f"\nnext: edit the run configs in {configs} for your machine, then\n"
          f"  heron config check {configs}/injector_9d.yaml\n"
          f"  heron serve --configs {configs}\n"
          f"and open {args.directory / 'phoebus' / 'heron.bob'} in Phoebus with P=HERON:")
    return 0
