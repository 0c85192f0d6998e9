"""A run's evaluations as files: Heron's CSV and Parquet (every column) and Xopt's data (CSV), as text or
bytes, so that `heron runs export` writes them to a file and `heron web` serves them."""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from typing import Any

from service.store.db import Evaluation, evaluation_rows, xopt_columns, xopt_rows


def heron_csv(evaluations: Sequence[Evaluation]) -> str:
    """Every column of every evaluation (`evaluation_rows`); an empty cell where a value is missing."""
    rows = evaluation_rows(evaluations)
    return _csv(list(dict.fromkeys(k for row in rows for k in row)), rows, str)  # every row's keys, first seen first


def heron_parquet(evaluations: Sequence[Evaluation]) -> bytes:
    """The same columns as Parquet (needs pyarrow, `heron[export]`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = io.BytesIO()
    pq.write_table(pa.Table.from_pylist(evaluation_rows(evaluations)), out)
    return out.getvalue()


def xopt_csv(evaluations: Sequence[Evaluation], config: Mapping[str, Any]) -> tuple[str, int]:
    """Xopt's data (`X.add_data(pandas.read_csv(f))`) and how many evaluations it holds (the observed ones)."""
    rows = xopt_rows(evaluations, config)
    return _csv([col for col, _, _ in xopt_columns(config)], rows, repr), len(rows)


def _csv(columns: list[str], rows: Sequence[Mapping[str, Any]], cell: Any) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=columns)
    writer.writeheader()
    writer.writerows({k: "" if v is None else cell(v) for k, v in row.items()} for row in rows)
    return out.getvalue()
