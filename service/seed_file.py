"""Evaluations saved by Xopt or Badger, as rows, for seeding a run (`initial: {kind: from_file}`).

Three shapes: Xopt's data as CSV (`X.data.to_csv`, or `heron runs export --format xopt`), as Parquet
(with pyarrow, `heron[export]`), and a YAML document with a `data:` section, which is what
`Xopt.dump` writes and what Badger archives a run as (a routine with its data). Nothing here is
unpickled. Rows Xopt marked as failed (`xopt_error`) are left out.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from service.config import read_yaml
from service.errors import ConfigError
from service.problem import MAX_COUNT

Row = dict[str, Any]


def read_rows(path: Path) -> tuple[list[Row], list[str] | None]:
    """The file's evaluations, and the VOCS variable names it declares (a YAML document; None for a table)."""
    if not path.is_file():
        raise ConfigError(f"initial.file: no file {path}")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        with path.open(newline="") as f:
            rows: list[Row] = list(itertools.islice(csv.DictReader(f), MAX_COUNT + 1))
        names = None
    elif suffix == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise ConfigError("initial.file: reading Parquet needs pyarrow (pip install 'heron[export]')") from None
        rows, names = pq.read_table(path).to_pylist(), None
    elif suffix in (".yaml", ".yml"):
        rows, names = _yaml_rows(path)
    else:
        raise ConfigError(f"initial.file: {path.name}: expected Xopt data (.csv, .parquet) or an Xopt dump / "
                          "Badger run archive (.yaml)")
    if len(rows) > MAX_COUNT:
        raise ConfigError(f"initial.file: {path.name} holds over {MAX_COUNT} evaluations; seed from fewer")
    return [r for r in rows if not _failed(r)], names


def _yaml_rows(path: Path) -> tuple[list[Row], list[str] | None]:
    doc = read_yaml(path)
    data = doc.get("data") if isinstance(doc, Mapping) else None
    if not isinstance(data, Mapping) or not data:
        raise ConfigError(f"initial.file: {path.name} holds no data: section (an Xopt dump or a Badger run archive)")
    columns = {str(k): list(v.values()) if isinstance(v, Mapping) else list(v) for k, v in data.items()}
    if len({len(c) for c in columns.values()}) != 1:
        raise ConfigError(f"initial.file: {path.name}: its data columns differ in length")
    n = len(next(iter(columns.values())))
    generator = doc.get("generator")
    vocs = generator.get("vocs") if isinstance(generator, Mapping) else None
    vocs = vocs if isinstance(vocs, Mapping) else doc.get("vocs")  # Xopt 3 / Badger 1.x, else Xopt 2
    declared = vocs.get("variables") if isinstance(vocs, Mapping) else None
    names = list(declared) if isinstance(declared, Mapping) else None
    return [{k: c[i] for k, c in columns.items()} for i in range(n)], names


def _failed(row: Row) -> bool:
    return str(row.get("xopt_error", "")).strip().lower() in ("true", "1")


def number(value: Any) -> float | None:
    """A cell as a finite float; None for an empty, NaN or non-numeric cell."""
    if isinstance(value, bool):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None
