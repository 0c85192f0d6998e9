import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.machine import Guard, GuardViolation
from service.problem import Variable
from tests.service.machine.toy import Recorder

FLOATS = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
ODD = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])


def var(name: str, low: float, high: float, travel: float | None = None) -> Variable:
    return Variable(name=name, low=low, high=high, max_travel=travel)


@st.composite
def guarded_setup(draw):
    """Random limits for 1..4 setpoints, a start inside them, and ≥25 random proposals."""
    n = draw(st.integers(1, 4))
    names = [f"PV{i}:BCTRL" for i in range(n)]
    limits, start = {}, {}
    for name in names:
        low = draw(FLOATS)
        high = low + draw(st.floats(min_value=0, max_value=100))
        travel = draw(st.one_of(st.none(), st.floats(min_value=1e-6, max_value=50)))
        limits[name] = var(name, low, high, travel)
        start[name] = draw(st.floats(min_value=low, max_value=high))
    value = st.one_of(FLOATS, ODD, st.sampled_from(sorted({v for lim in limits.values() for v in (lim.low, lim.high)})))
    proposal = st.tuples(
        st.sampled_from(["write", "move"]),
        st.dictionaries(st.sampled_from([*names, "OTHER:BCTRL"]), value, min_size=1),
    )
    return limits, start, draw(st.lists(proposal, min_size=25, max_size=40))


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(guarded_setup())
def test_no_write_outside_bounds_or_beyond_travel_reaches_the_machine(setup):
    # 500 configs × ≥25 proposals: over 12,500 random proposals, with writes and ramped moves.
    limits, start, proposals = setup
    machine = Recorder({**start, "OTHER:BCTRL": 0.0})
    guard = Guard(machine, list(limits.values()))
    for how, setpoints in proposals:
        try:
            (guard.write if how == "write" else guard.move)(setpoints, "fuzz")
        except (GuardViolation, KeyError):
            pass
    for pv, old, new in machine.writes:
        lim = limits[pv]  # KeyError here would mean a write to a PV not on the allowlist
        assert lim.low <= new <= lim.high
        assert lim.max_travel is None or abs(new - old) <= lim.max_travel


def test_move_ramps_in_steps_of_at_most_max_travel():
    machine = Recorder({"A": 0.0, "B": 0.0})
    guard = Guard(machine, [var("A", -10, 10, 0.3), var("B", -10, 10, None)])
    settles = []
    n = guard.move({"A": 1.0, "B": -5.0}, "test", between=lambda: settles.append(dict(machine.values)))
    assert n == 4 and len(settles) == 4
    assert machine.values == {"A": 1.0, "B": -5.0}
    steps = [new - old for pv, old, new in machine.writes if pv == "A"]
    assert all(abs(s) <= 0.3 for s in steps) and sum(steps) == pytest.approx(1.0)


def test_refused_write_touches_nothing_and_names_the_reason():
    machine = Recorder({"A": 0.0, "B": 0.0})
    guard = Guard(machine, [var("A", -1, 1, 0.5), var("B", -1, 1, 0.5)])
    for bad, words in [({"A": 0.2, "B": 2.0}, "outside its bounds"), ({"A": 0.6}, "max travel"),
                       ({"A": 0.1, "Z": 0.0}, "not a setpoint"), ({"A": math.nan}, "non-finite")]:
        with pytest.raises(GuardViolation, match=words):
            guard.write(bad, "test")
    assert machine.writes == []


def test_dry_run_journals_but_never_writes():
    machine = Recorder({"A": 0.0})
    journal = []
    guard = Guard(machine, [var("A", -1, 1, 0.25)], dry_run=True, journal=lambda recs, wait: journal.extend(recs))
    guard.move({"A": 1.0}, "dry")
    assert machine.writes == []
    assert [(r.old, r.new, r.dry_run) for r in journal] == [
        (0.0, 0.25, True),
        (0.25, 0.5, True),
        (0.5, 0.75, True),
        (0.75, 1.0, True),
    ]


def test_journal_is_written_before_the_machine():
    order = []

    class Watching(Recorder):
        def write(self, setpoints, reason):
            order.append("machine")
            super().write(setpoints, reason)

    guard = Guard(
        Watching({"A": 0.0}),
        [var("A", -1, 1)],
        journal=lambda recs, wait: order.append(("journal", recs[0].old, recs[0].new, recs[0].reason)),
    )
    guard.write({"A": 0.5}, "why")
    assert order == [("journal", 0.0, 0.5, "why"), "machine"]


def test_a_start_outside_the_bounds_can_be_restored_but_not_exceeded():
    machine = Recorder({"A": 3.0})  # the operator left A outside the optimization box [-1, 1]
    guard = Guard(machine, [var("A", -1, 1, 1.5)])
    snapshot = guard.snapshot(["A"])
    assert guard.limits["A"] == var("A", -1, 3.0, 1.5)
    guard.move({"A": 0.0}, "optimize")
    guard.move(snapshot, "restore")
    assert machine.values["A"] == 3.0
    with pytest.raises(GuardViolation, match="outside its bounds"):
        guard.write({"A": 3.1}, "beyond the snapshot")
    with pytest.raises(TypeError):
        guard.limits["A"] = var("A", -10, 10)  # no widening but through allow()
