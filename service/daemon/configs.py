"""The configs folder: a run config named as START and CONFIG name it, and the names CONFIGS lists."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import structlog

from service.errors import ConfigError

log = structlog.get_logger(__name__)

CONFIG_SUFFIXES = (".yaml", ".yml")


def config_path(configs: Path, name: str) -> Path:
    """The file of config `name` (or `name.yaml`) inside the configs folder, nowhere else."""
    name = name.strip()
    if not name:
        raise ConfigError("CONFIG is empty: write the name of a run config first")
    if "/" in name or "\\" in name or name.startswith("."):
        raise ConfigError(f"CONFIG {name!r}: give a config name from the configs folder, not a path")
    path = configs / name
    if path.suffix not in CONFIG_SUFFIXES:
        path = next((p for p in (configs / (name + s) for s in CONFIG_SUFFIXES) if p.exists()), path)
    if not path.exists():
        known = config_names(configs)
        raise ConfigError(f"no run config {name!r} in the configs folder; known: {', '.join(known) or 'none'}")
    return path


@functools.cache  # CONFIGS is refreshed every second: one log line per file is enough
def _skip_undecodable(name: bytes) -> None:
    log.warning("config file skipped: its name is not UTF-8", file=name.decode(errors="replace"))


def config_names(configs: Path) -> list[str]:
    """The names START takes (file stems of the configs folder's YAML files), sorted."""
    try:
        files = [p for p in configs.iterdir() if p.suffix in CONFIG_SUFFIXES and not p.name.startswith(".")]
    except OSError:
        return []
    names = set()
    for p in files:
        try:
            p.stem.encode()  # a name that is not UTF-8 (os.fsdecode's surrogates) cannot go into CONFIGS
        except UnicodeEncodeError:
            _skip_undecodable(os.fsencode(p.name))
            continue
        names.add(p.stem)
    return sorted(names)
