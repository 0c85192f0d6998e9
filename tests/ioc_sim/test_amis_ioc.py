"""The AMIS IOC over Channel Access: quadrupoles, transmission, species, beam loss, a served mismatch,
and a restart of the process."""

from __future__ import annotations

import epics
import pytest

from models.amis import AMIS_INPUTS
from models.mismatch import Mismatch, MismatchedModel
from models.registry import machine

from .conftest import AMIS_MISMATCH

# The timeout covers fixture setup too: the first test also waits for the package's IOCs to start
# (ServerProcess allows 120 s under load; 15 s measured at load average 12).
pytestmark = pytest.mark.timeout(150)

AMIS = machine("amis")

OUTPUTS = ("AMIS:FC1:CURRENT", "AMIS:TGT:CURRENT", "transmission")
Q3 = "AMIS:Q3:CURRENT"


def read(name: str) -> dict:
    md = epics.get_pv(name, form="time").get_with_metadata(use_monitor=False, timeout=2.0)
    assert md is not None, f"{name} did not answer"
    return md


def get(name: str):
    return read(name)["value"]


def served_model(species: str) -> MismatchedModel:
    return MismatchedModel(AMIS.served_model(species=species), Mismatch.model_validate(AMIS_MISMATCH))


def test_quadrupoles_have_setpoints_with_limits_and_readbacks(amis):
    for c in AMIS_INPUTS:
        assert (get(c.name + ".DRVL"), get(c.name + ".DRVH")) == pytest.approx((c.low, c.high))
        assert get(c.name + "_RBV") == pytest.approx(c.default, abs=1e-3 * (c.high - c.low))
    before = get(Q3)
    epics.caput(Q3, get(Q3 + ".DRVH") + 1, wait=True)
    assert get(Q3) == before


def test_species_switch_serves_the_other_species_model_with_the_mismatch(amis):
    amis.set_noise(output=0.0, readback=0.0)
    seen = {}
    for species in AMIS.species:
        amis.set_species(species)
        want = served_model(species).evaluate({})
        for name in OUTPUTS:
            assert get(name) == pytest.approx(float(want[name]), rel=1e-9), (species, name)
        seen[species] = get("transmission")
    assert seen["14N"] != pytest.approx(seen["16O"], rel=1e-3)
    # The mismatch is served: the nominal model would read differently.
    assert seen["14N"] != pytest.approx(float(AMIS.served_model(species="14N").evaluate({})["transmission"]), rel=1e-3)
    amis.reset()
    assert get("SIM:AMIS:SPECIES") == 0  # reset brings the default species back


def test_beam_loss_collapses_transmission_with_a_major_alarm(amis):
    amis.set_noise(output=0.0)
    fc1, transmission = get("AMIS:FC1:CURRENT"), get("transmission")
    amis.fault("beam_loss")
    md = read("transmission")
    assert md["value"] == pytest.approx(0.01 * transmission, rel=1e-9)
    assert (md["severity"], md["status"]) == (2, 5)  # MAJOR / LOLO
    assert read("AMIS:TGT:CURRENT")["severity"] == 2
    fc1_now = read("AMIS:FC1:CURRENT")  # upstream of the loss
    assert fc1_now["value"] == pytest.approx(fc1, rel=1e-9) and fc1_now["severity"] == 0
    amis.fault("beam_loss", on=False)
    assert get("transmission") == pytest.approx(transmission, rel=1e-9)


def test_the_ioc_comes_back_after_a_restart(amis, iocs):
    epics.caput(Q3, 2.0, wait=True)
    iocs["amis"].restart()
    assert get(Q3) == pytest.approx(AMIS_INPUTS[2].default)  # a fresh IOC starts at the defaults
    epics.caput(Q3, 2.0, wait=True)
    assert get(Q3) == 2.0
