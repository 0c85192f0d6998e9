"""Assembling the IOC in-process: the command line's errors, the PV table, the AMIS beam currents."""

from __future__ import annotations

import pytest
import structlog
import torch

from ioc_sim.assemble import assemble
from models.amis import AMIS_INPUTS, AMIS_OUTPUTS
from models.amis.beam_currents import WithBeamCurrents
from models.base import Channel, MachineModel
from models.mismatch import Mismatch
from service.cli import main
from tests.lab_model import GUN, Q1, SIGMA, X, make_lab_model


@pytest.fixture(autouse=True)
def _unconfigured_logging():
    # `main` points structlog at this test's captured stderr, which is closed after the test.
    yield
    structlog.reset_defaults()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--noise", "-1"], "--noise: Input should be greater than or equal to 0"),
        (["--slew", "0"], "--slew: Input should be greater than 0"),
        (["--species", "16O"], "injector has species none"),
    ],
)
def test_bad_flags_are_refused_naming_the_flag(flags, message, capsys):
    assert main(["sim-ioc", "--machine", "injector", "--list-pvs", *flags]) == 2
    captured = capsys.readouterr()
    assert message in captured.out + captured.err


def test_list_pvs_tells_read_only_from_writable(capsys):
    assert main(["sim-ioc", "--machine", "amis", "--list-pvs"]) == 0
    rows = dict(line.split("\t")[0::2] for line in capsys.readouterr().out.splitlines() if "\t" in line)
    assert rows["AMIS:Q1:CURRENT"] == "RW" and rows["AMIS:Q1:CURRENT_RBV"] == "RO"
    assert rows["transmission"] == "RO" and rows["SIM:AMIS:FAULT:INVALID"] == "RW"


def test_tune_measured_makes_the_laser_a_setpoint_with_a_readback(capsys):
    assert main(["sim-ioc", "--machine", "injector", "--list-pvs", "--tune-measured"]) == 0
    rows = dict(line.split("\t")[0::2] for line in capsys.readouterr().out.splitlines() if "\t" in line)
    assert rows["CAMR:IN20:186:R_DIST"] == "RW" and rows["CAMR:IN20:186:R_DIST_RBV"] == "RO"
    assert rows["FBCK:BCI0:1:CHRG_S"] == "RO"  # fixed in the model: still read-only


def test_species_picks_the_model_served_at_start():
    ioc = assemble("amis", species="16O")
    assert ioc.species.value == "16O" and ioc.start_species == "16O"
    assert ioc.machine.model.model is ioc.species_models["16O"]


def test_a_shipped_mismatch_is_served_by_name_and_an_unknown_name_is_refused(capsys):
    assert main(["sim-ioc", "--machine", "injector", "--mismatch", "lcls_experiment", "--list-pvs"]) == 0
    assert main(["sim-ioc", "--machine", "injector", "--mismatch", "lcls_mid", "--list-pvs"]) == 2
    captured = capsys.readouterr()
    refusal = "'lcls_mid': no such file, nor a shipped mismatch (lcls_experiment, lcls_mild)"
    assert refusal in captured.out + captured.err


def test_a_mismatch_naming_unknown_channels_is_refused():
    with pytest.raises(ValueError, match=r"mismatch.input_offset: unknown channels \['Q9'\]"):
        assemble("amis", mismatch=Mismatch(input_offset={"Q9": 1.0}))


class Transmission(MachineModel):
    def __init__(self):
        super().__init__(AMIS_INPUTS, [Channel(name="transmission", unit="", low=0, high=1, default=0)])

    def forward(self, x):
        return (x[..., :1] / 100.0).clamp(0, 1)


def test_a_transmission_model_gets_the_beam_currents_it_is_made_of():
    model = WithBeamCurrents(Transmission(), fc1_current=80.0)
    assert model.outputs == AMIS_OUTPUTS
    y = model(torch.tensor([[25.0, 0, 0, 0, 0], [50.0, 0, 0, 0, 0]], dtype=torch.float64))
    assert y.tolist() == [[80.0, 20.0, 0.25], [80.0, 40.0, 0.5]]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return make_lab_model(tmp_path_factory.mktemp("lab"))


def test_a_lab_model_is_served_with_every_pv_listed_and_its_read_only_input_read_only(lab, capsys):
    lume, path = lab
    assert main(["sim-ioc", "--model", str(path), "--trust-model", "--list-pvs"]) == 0  # the model alone
    rows = {line.split("\t")[0]: line.split("\t")[2] for line in capsys.readouterr().out.splitlines() if "\t" in line}
    assert {n: rows[n] for n in (Q1, Q1 + "_RBV", GUN, SIGMA, X)} == {
        Q1: "RW", Q1 + "_RBV": "RO", GUN: "RO", SIGMA: "RO", X: "RO"}
    assert GUN + "_RBV" not in rows  # read-only: one PV at its default, nothing to set
    assert rows["SIM:MODEL:RESET"] == "RW"  # the simulator's controls, named for no machine


def test_sim_ioc_needs_a_machine_or_a_model(capsys):
    assert main(["sim-ioc", "--list-pvs"]) == 2
    out = capsys.readouterr()
    assert "give --machine NAME, or --model PATH" in out.out + out.err


def test_a_lab_output_without_a_range_gets_no_limits_and_a_precision_from_its_value(lab):
    lume, path = lab
    ioc = assemble("injector", model=path, trust_model=True)  # a registry machine's IOC serving the lab's model
    sigma = ioc.output_pvs[SIGMA]
    value = float(lume.evaluate({})[SIGMA])  # ≈ 5.8 mm: 4 significant digits are 3 after the point
    assert sigma.value == pytest.approx(value, rel=1e-6)
    assert (sigma.lower_disp_limit, sigma.upper_disp_limit) == (0.0, 0.0)  # EPICS' "no limits"
    assert sigma.precision == 3
    assert (ioc.output_pvs[X].lower_disp_limit, ioc.output_pvs[X].upper_disp_limit) == (-20.0, 20.0)
    q1 = ioc.setpoint_pvs[0]
    assert (q1.lower_ctrl_limit, q1.upper_ctrl_limit, q1.units) == (-3.0, 3.0, "A")
    gun = ioc.pvdb[GUN]
    assert gun.value == 5.0 and gun.units == "MeV"


@pytest.mark.parametrize(
    "break_it, words",
    [
        (lambda p: None, "--trust-model"),  # not trusted: refused before anything is unpickled
        (lambda p: (p.parent / "model_config_model.pt").write_bytes(b"not a pickle"), "lume-torch could not load it"),
        (lambda p: p.write_text("model_class: TorchModel\ninput_variables: [\n"), "not readable as YAML"),
    ],
)
def test_a_model_that_cannot_be_served_is_one_clear_line(tmp_path, break_it, words, capsys):
    _, path = make_lab_model(tmp_path)
    break_it(path)
    trust = [] if words == "--trust-model" else ["--trust-model"]
    assert main(["sim-ioc", "--machine", "injector", "--model", str(path), *trust, "--list-pvs"]) == 2
    out = capsys.readouterr()
    lines = [line for line in (out.out + out.err).splitlines() if "cannot start the IOC" in line]
    assert len(lines) == 1 and words in lines[0], out.out + out.err
    assert "Traceback" not in out.out + out.err
