"""What an operator's tools see of the run-control PVs over CA: record fields, units, text, the configs,
progress through the initial points, one timestamped update per evaluation, and seeding by SEED_RUN.

caproto's own command-line client (`caproto-get`, what the README prints) and pyepics (a screen's
libca) are the clients, against the package's daemon and simulated IOC.
"""

import math
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import caproto as ca
import epics
import pytest
import yaml
from ca_helpers import NamedClient

from service.store import RunStore
from tests.service.daemon.conftest import OPERATOR, PREFIX, SMALL, command, get, msg, wait_state
from tests.service.daemon.test_ca import start
from tests.service.daemon.test_screen import SCREEN, by_name, run_script

pytestmark = pytest.mark.timeout(180)

RECORDS = {
    "CMD": "mbbo", "CMD_SEQ": "longin", "CONFIG": "stringout", "TARGET_RUN": "stringout", "SEED_RUN": "stringout",
    "CONFIGS": "waveform", "STATE": "mbbi", "MSG": "lsi", "LAST_REFUSAL": "lsi", "UNRESTORED": "stringin",
    "STEP": "longin", "MAX_STEPS": "longin", "EVAL": "longin",
    "N_EVAL": "longin", "OBJ": "ai", "OBJ_BEST": "ai", "VAR_NAMES": "waveform", "VAR_UNITS": "waveform",
    "VAR_VALUES": "waveform", "VAR_BEST": "waveform", "VAR_INITIAL": "waveform", "VAR_LOW": "waveform",
    "VAR_HIGH": "waveform", "PRIOR_W": "ai", "PRIOR_R": "ai", "PRIOR_MAE": "ai", "STEP_TIME": "ai",
    "RUN_ID": "stringin", "HEARTBEAT": "longin", "DRY_RUN": "bo",
    "CON_NAMES": "waveform", "CON_VALUES": "waveform", "CON_LIMITS": "waveform", "CON_VIOLATIONS": "waveform",
    "CON_PRIOR_W": "waveform", "VIOLATIONS": "longin",
}


def caproto_get(*args: str) -> list[str]:
    """`caproto-get ARGS` as a user runs it (no repeater: the test must not leave one behind); its lines."""
    exe = Path(sys.executable).with_name("caproto-get")
    done = subprocess.run([str(exe), "--no-repeater", *args], capture_output=True, text=True, timeout=60, check=True)
    return done.stdout.splitlines()


def test_every_pv_is_a_record_whose_fields_answer_and_none_can_be_written(daemon, ca_ports):
    from service.daemon.server import RunControl

    served = {n.removeprefix("X:") for n in RunControl(prefix="X:", runner=_runner()).pvdb}
    assert served == set(RECORDS)
    for pv, rtyp in RECORDS.items():
        assert get(pv + ".RTYP") == rtyp, pv
        assert 0 < len(get(pv + ".DESC")) <= 40, pv  # the doc as .DESC (a longer one would be served empty)
        assert get(pv + ".SEVR", as_string=True) in ("NO_ALARM", "MINOR", "MAJOR"), pv  # the PV's own alarm
    assert get("UNRESTORED.SEVR", as_string=True) == ("MINOR" if get("UNRESTORED") else "NO_ALARM")
    assert get("STATE.SEVR", as_string=True) == ("MAJOR" if get("STATE", as_string=True) == "FAULT" else "NO_ALARM")
    with NamedClient(ca_ports.daemon, host="localhost", user="op") as here:  # this host may write CMD itself
        assert here.access(PREFIX + "CMD") == ca.AccessRights.READ | ca.AccessRights.WRITE
        for field in ("CMD.DESC", "CMD.PROC", "CONFIG.DESC", "OBJ.EGU", "OBJ.MDEL", "STATE.ZRST"):
            assert here.access(PREFIX + field) == ca.AccessRights.READ, field
            assert here.refused(PREFIX + field, "x" if field.endswith(("DESC", "EGU", "ZRST")) else 1), field
    assert get("CMD.DESC") == "command; CMD_SEQ +1 when accepted"


def _runner():
    import tempfile

    from service.daemon.runner import Runner

    folder = Path(tempfile.mkdtemp())
    return Runner(RunStore(folder / "s.sqlite"), folder, lambda: None)


def test_msg_reads_as_text_and_its_val_dollar_field_as_the_whole_line(machine, configs):
    assert command("START", "nope") == 0
    full = f"START refused: no run config 'nope' in the configs folder; known: {', '.join(names(configs))}"
    assert msg() == full  # pyepics: get("MSG.VAL$", as_string=True, count=256)
    assert get("MSG") == full[:40]  # a DBR_STRING read: the first 40 characters, as text
    (line,) = caproto_get(PREFIX + "MSG")
    assert line.split(None, 1) == [PREFIX + "MSG", f"[{full[:40]}]"]
    (line,) = caproto_get("-S", PREFIX + "MSG.VAL$")
    assert line.split(None, 1) == [PREFIX + "MSG.VAL$", full]  # -S: as a string, no brackets


def names(configs: Path) -> list[str]:
    """The config names in the package's configs folder, as START takes them."""
    return sorted(p.stem for p in configs.glob("*.yaml"))


def configs_pv() -> list[str]:
    # all of it: pyepics asks again for the length of the last value it got, and a longer list comes back cut
    return list(get("CONFIGS", count=256))


def test_configs_lists_the_configs_folder_and_follows_it(daemon, configs):
    before = names(configs)
    assert {"broken", "long", "small"} <= set(before) and configs_pv() == before
    (line,) = caproto_get(PREFIX + "CONFIGS")
    assert line.split(None, 1) == [PREFIX + "CONFIGS", f"[{' '.join(before)}]"]
    extra = configs / "extra.yaml"
    extra.write_text(yaml.safe_dump(SMALL))
    try:
        t0 = time.monotonic()
        while "extra" not in configs_pv() and time.monotonic() - t0 < 5:
            time.sleep(0.1)
        assert configs_pv() == sorted([*before, "extra"])
    finally:
        extra.unlink()


class Monitor:
    """Every update pyepics delivers for one PV: (value, the server's timestamp)."""

    def __init__(self, name: str, **kw):
        self.updates: list[tuple[object, float]] = []
        self.pv = epics.PV(PREFIX + name, form="time", auto_monitor=True, callback=self._got, **kw)
        assert self.pv.wait_for_connection(5), name

    def _got(self, value=None, timestamp=None, char_value=None, **kw):
        self.updates.append((char_value if self.pv.type in ("char", "time_char") else value, timestamp))

    def close(self):
        self.pv.clear_callbacks()
        self.pv.disconnect()


def test_a_run_shows_initial_progress_units_bounds_and_one_stamped_update_per_evaluation(machine, store_path):
    watched = ["EVAL", "STEP", "OBJ", "OBJ_BEST", "PRIOR_W", "PRIOR_R", "PRIOR_MAE", "VAR_VALUES"]
    monitors = {name: Monitor(name) for name in watched}
    text = Monitor("MSG.VAL$")
    try:
        run_id = start("small", store_path)
        assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
        time.sleep(0.3)  # the last updates' monitors
    finally:
        for m in [*monitors.values(), text]:
            m.close()
    evals = RunStore(store_path).evaluations(run_id)
    assert get("N_EVAL") == 2 + 5 == len(evals) and get("EVAL") == 7 and get("STEP") == 5
    # Initial points count in MSG and EVAL; STEP counts only optimization steps.
    lines = [str(v) for v, _ in text.updates]
    assert any(f"run {run_id}: initial 1/2, objective" in t for t in lines), lines
    assert any(f"run {run_id}: initial 2/2, objective" in t for t in lines), lines
    assert not any("initial 0/" in t for t in lines)
    steps_when = {v: t for v, t in monitors["STEP"].updates}
    evals_when = {v: t for v, t in monitors["EVAL"].updates}
    assert steps_when.get(1, math.inf) > evals_when[2]  # step 1 comes after both initial points
    # One update per evaluation on each per-evaluation PV, stamped with the evaluation's stored time.
    for name, expected in [("EVAL", [e.idx + 1 for e in evals]), ("OBJ", [e.objective for e in evals]),
                           ("PRIOR_W", [e.prior_w for e in evals]), ("PRIOR_R", [e.prior_r for e in evals])]:
        stamped = {t: v for v, t in monitors[name].updates}
        for e, want in zip(evals, expected):
            got = _at(stamped, e.t)
            assert got is not None, (name, e.idx)
            assert (math.isnan(got) and (want is None or math.isnan(want))) or got == pytest.approx(want), (name, e.idx)
    best = _at({t: v for v, t in monitors["OBJ_BEST"].updates}, evals[-1].t)
    assert best == pytest.approx(min(e.objective for e in evals))
    # Units and bounds from the run config.
    assert get("OBJ.EGU") == get("OBJ_BEST.EGU") == get("PRIOR_MAE.EGU") == "um"
    assert epics.PV(PREFIX + "OBJ", form="ctrl").get_ctrlvars(timeout=5)["units"] == "um"
    assert list(get("VAR_UNITS")) == ["kG"] * 3
    assert list(get("VAR_LOW")) == [v["low"] for v in SMALL["variables"]]
    assert list(get("VAR_HIGH")) == [v["high"] for v in SMALL["variables"]]
    (line,) = caproto_get(PREFIX + "OBJ.EGU")
    assert line.split() == [PREFIX + "OBJ.EGU", "[um]"]
    # The screen's variables table, its script fed what the daemon serves.
    table = by_name(ET.parse(SCREEN).getroot(), "variables")
    served = {n: get(n) for n in ("VAR_NAMES", "VAR_UNITS", "VAR_VALUES", "VAR_BEST", "VAR_INITIAL", "VAR_LOW",
                                  "VAR_HIGH")}
    rows = run_script(table, served).rows
    assert [(r[0], r[1], float(r[5]), float(r[6])) for r in rows] == [
        (v["name"], "kG", v["low"], v["high"]) for v in SMALL["variables"]]
    assert [float(r[4]) for r in rows] == pytest.approx(list(OPERATOR.values()), abs=1e-5)  # at start: "%.6g"


def _at(stamped: dict[float, object], t: float):
    """The value stamped with time t (to the microsecond: the CA timestamp has nanoseconds)."""
    return next((v for when, v in stamped.items() if when is not None and abs(when - t) < 1e-6), None)


def test_seed_run_starts_from_an_earlier_runs_data_without_writing_for_it(machine, store_path):
    first = start("small", store_path)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    assert epics.caput(PREFIX + "SEED_RUN", first[:15], wait=True, timeout=5) == 1
    try:
        second = start("small", store_path)
        assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    finally:
        assert epics.caput(PREFIX + "SEED_RUN", "", wait=True, timeout=5) == 1
    store = RunStore(store_path)
    initial = yaml.safe_load(store.run(second).config_yaml)["initial"]
    assert (initial["kind"], initial["run"]) == ("from_run", first)  # the full id, as stored
    assert store.events(second)[0].message == f"seeded with 7 evaluations of run {first}"
    assert [e.kind for e in store.evaluations(second)] == ["initial"] + ["step"] * 5
    assert store.writes(second)[0].reason == "step 1"  # nothing written for the seed, nor the current point
