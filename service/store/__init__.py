"""The run store (SQLite) and the `heron runs` command."""

from service.store.db import (
    Evaluation,
    Event,
    RunRecord,
    RunStore,
    evaluation_rows,
    overhead_s,
    xopt_columns,
    xopt_rows,
)

__all__ = ["Evaluation", "Event", "RunRecord", "RunStore", "evaluation_rows", "overhead_s", "xopt_columns", "xopt_rows"]
