"""The run-control PVs over PV Access (`heron serve --protocols ca,pva`): every PV as service.pva_mirror
serves it, the command PVs under the same access rules as over CA, and one PV only PV Access carries
well: `EVALUATIONS`, the current run's evaluations as an NTTable (eval, objective, best, the prior's w,
r and MAE, each variable and each constraint, as columns x0…, c0…; `labels` gives their names),
posted once per evaluation.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

from p4p import Value
from p4p.nt import NTTable
from p4p.server.thread import SharedPV

from service.daemon.server import RunControl
from service.daemon.status import RunStatus
from service.pva_mirror import PvaMirror

FIXED = ("eval", "obj", "obj_best", "prior_w", "prior_r", "prior_mae")


class PvaRunControl(PvaMirror):
    """The run-control PVs over PV Access: the caproto PVs mirrored, and the EVALUATIONS table."""

    def __init__(self, group: RunControl, loop: asyncio.AbstractEventLoop, interfaces: Sequence[str]):
        self.group = group
        self._nt = _table_type(0, 0)
        self._table = SharedPV(nt=self._nt, initial=_table(self._nt, list(FIXED), {}))
        self._columns: tuple[int, int] = (0, 0)
        self._shown: tuple[str, int] = ("", -1)  # the run and how many of its evaluations the table holds
        super().__init__(group.pvdb, loop, interfaces, extra={group.prefix + "EVALUATIONS": self._table})

    def sync(self) -> None:
        """Post what changed: the mirrored PVs, and the table when the run or its number of evaluations changed."""
        super().sync()
        self._post_table(self.group.runner.status())

    def _post_table(self, st: RunStatus) -> None:
        if (st.run_id, len(st.samples)) == self._shown:
            return
        names, constraints = [n for n in st.var_names if n], [n for n in st.con_names if n]
        columns: dict[str, list] = {c: [] for c in FIXED}
        columns |= {f"x{i}": [] for i in range(len(names))} | {f"c{i}": [] for i in range(len(constraints))}
        for s in st.samples:
            for c, v in zip(FIXED, (s.eval, s.obj, s.obj_best, s.prior_w, s.prior_r, s.prior_mae), strict=True):
                columns[c].append(v)
            for i, v in enumerate(s.var_values[:len(names)]):
                columns[f"x{i}"].append(v)
            for i, v in enumerate(s.con_values[:len(constraints)]):
                columns[f"c{i}"].append(v)
        labels = [*FIXED, *names, *constraints]
        if (len(names), len(constraints)) != self._columns:  # a run of other variables: another table type
            self._nt = _table_type(len(names), len(constraints))
            self._table.close()
            self._table.open(_table(self._nt, labels, columns), nt=self._nt)
            self._columns = (len(names), len(constraints))
        else:
            self._table.post(_table(self._nt, labels, columns))
        self._shown = (st.run_id, len(st.samples))


def _table_type(n_variables: int, n_constraints: int) -> Any:
    columns = [("eval", "i")] + [(c, "d") for c in FIXED[1:]]  # each column's element type
    columns += [(f"x{i}", "d") for i in range(n_variables)] + [(f"c{i}", "d") for i in range(n_constraints)]
    return NTTable(columns)


def _table(nt: Any, labels: list[str], columns: dict[str, list]) -> Value:
    """The table, its labels the variables' and constraints' own names (NTTable.wrap would use x0, c0, ...)."""
    return Value(nt.type, {"labels": labels, "value": columns})
