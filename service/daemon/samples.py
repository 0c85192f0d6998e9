"""One evaluation as the per-evaluation PVs show it: each value stamped with the evaluation's own time.

The run appends one `Sample` per evaluation to the status; the server writes every sample it has not
written yet, so a strip chart or an archiver gets one point per evaluation even when two evaluations
fall within one publishing period, or when a value (say the prior weight) did not change.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from service.store import Evaluation


@dataclass(frozen=True)
class Sample:
    """One evaluation's values for the per-evaluation PVs (NaN where there is none), stamped with its time `t`."""

    eval: int  # evaluations of the run so far, this one included
    t: float  # when it was stored (seconds since the epoch)
    obj: float
    obj_best: float
    prior_w: float
    prior_r: float
    prior_mae: float
    var_values: tuple[float, ...]
    var_best: tuple[float, ...]
    con_values: tuple[float, ...] = ()  # each constraint's value (NaN: not measured), in config order
    con_violations: tuple[float, ...] = ()  # evaluations so far on which each did not hold
    violations: int = 0  # evaluations so far on which any did not hold
    msg: str = ""  # the run's message after it (MSG): each evaluation's reaches the PV, however fast the next

    @classmethod
    def of(
        cls, e: Evaluation, names: Sequence[str], best: float | None, best_x: Sequence[float],
        con_violations: Sequence[int] = (), violations: int = 0, msg: str = "",
    ) -> Sample:
        """The sample of evaluation `e`: `names` orders its variables; `best`, `best_x` are the run's best so far."""
        return cls(
            eval=e.idx + 1,
            t=e.t,
            obj=nan_if_none(e.objective),
            obj_best=nan_if_none(best),
            prior_w=nan_if_none(e.prior_w),
            prior_r=nan_if_none(e.prior_r),
            prior_mae=nan_if_none(e.prior_mae),
            var_values=tuple(e.x[n] for n in names),
            var_best=tuple(best_x),
            con_values=tuple(nan_if_none(v) for v in e.constraints.values()),
            con_violations=tuple(float(n) for n in con_violations),
            violations=violations,
            msg=msg,
        )


def nan_if_none(v: float | None) -> float:
    """A value for a PV or a sample: NaN where there is none."""
    return math.nan if v is None else float(v)
