"""`heron config check FILE`: a run config and its prior model, checked as the daemon would, no machine."""

from __future__ import annotations

import pytest
import structlog
import yaml

from service import site_files
from service.cli import main
from tests.lab_model import Q1, Q2, SIGMA, make_lab_model


@pytest.fixture(autouse=True)
def _unconfigured_logging():
    yield  # `main` points structlog at this test's captured stderr, which is closed after the test
    structlog.reset_defaults()


def check(capsys, *args: str) -> tuple[int, list[str]]:
    code = main(["config", "check", *args])
    return code, [line for line in capsys.readouterr().out.splitlines() if line.startswith(args[0])]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return make_lab_model(tmp_path_factory.mktemp("lab") / "lab")[1]


def write(tmp_path, name: str, data: dict) -> str:
    path = tmp_path / "configs" / f"{name}.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return str(path)


def lab_run(lab, **prior) -> dict:
    return {
        "variables": [{"name": Q1, "low": -2.0, "high": 2.0}, {"name": Q2, "low": -4.0, "high": 2.0}],
        "objective": {"pvs": {"s": SIGMA}, "expression": "s"},
        "prior": {"model": str(lab), **prior},
    }


@pytest.mark.parametrize("name", ["injector_9d", "injector_9d_constrained", "injector_13d", "amis"])
def test_the_example_configs_check_out(capsys, name):
    code, lines = check(capsys, str(site_files.example_config(name)))
    assert code == 0 and lines[-1].endswith("ok (no machine was contacted; its drive limits are checked at START)")
    assert "prior: " in lines[0] and "SurrogateModel" in lines[0]


def test_every_problem_is_one_line_naming_its_field(tmp_path, capsys):
    bad = {
        "variables": [{"name": "Q1", "low": 1, "high": -1}, {"name": "Q2", "low": 0, "high": 1, "tolerance": 3}],
        "objective": {"pvs": {"s": "SIZE"}, "expression": "s", "direction": "down"},
        "steps": "many",
    }
    code, lines = check(capsys, write(tmp_path, "bad", bad))
    assert code == 1
    assert [line.split(": ", 2)[1] for line in lines] == [
        "variables.0", "variables.1.tolerance", "objective.direction", "steps"]


def test_the_prior_must_take_the_variables(tmp_path, capsys):
    run = {"variables": [{"name": "NOPE", "low": 0, "high": 1}], "objective": {
        "pvs": {"sx": "OTRS:IN20:571:XRMS"}, "expression": "sx"}, "prior": {"model": "injector"}}
    code, lines = check(capsys, write(tmp_path, "run", run))
    assert code == 1 and len(lines) == 1
    assert lines[0].startswith(f"{tmp_path}/configs/run.yaml: prior: variable names ['NOPE'] are not model inputs")


def test_a_pickled_prior_is_checked_with_the_daemons_trust_rules(tmp_path, capsys, lab):
    code, lines = check(capsys, write(tmp_path, "untrusted", lab_run(lab)))
    assert code == 1 and "prior.model: not trusted" in lines[0] and "--trust-model" in lines[0]
    path = write(tmp_path, "trusted", lab_run(lab, trust=True))
    code, lines = check(capsys, path)
    assert code == 1 and "no trusted model folder is given" in lines[0]
    code, lines = check(capsys, path, "--trusted-models", str(lab.parent))
    assert code == 0, lines
    assert "LumeTorchModel, 3 inputs, 2 outputs" in lines[0]
    assert lines[1].endswith(f"warning: variables.1 ({Q2}): bounds [-4, 2] leave the prior model's range [-3, 3]; "
                             "the prior extrapolates there")


def test_a_calibration_fitted_for_the_lab_model_is_loaded_with_it(tmp_path, capsys, lab):
    """The physicists' guide's recipe: fit calibration terms of the lab's model to measured pairs, save them beside the
    config, name both in it."""
    import torch

    from models.calibration import CalibratedModel
    from models.io import load_model

    model = load_model(lab, trust=True)
    x = torch.rand(64, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 4 - 2
    x[:, 2] = 5.0  # the gun energy: read-only, at its default
    machine = model(x + torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64))[:, :1]  # Q1 reads 0.3 A low
    calibrated = CalibratedModel(model, input_offsets=[Q1], input_scales=[])
    report = calibrated.fit(x, machine, output_names=[SIGMA])
    assert report.loss_after < 1e-6 * report.loss_before and abs(calibrated.terms()[0][Q1].offset - 0.3) < 1e-4
    (tmp_path / "configs").mkdir()
    calibrated.save(tmp_path / "configs" / "calibration.yaml")
    path = write(tmp_path, "calibrated", lab_run(lab, trust=True, calibration="calibration.yaml"))
    code, lines = check(capsys, path, "--trusted-models", str(lab.parent))
    assert code == 0 and "CalibratedModel, 3 inputs, 2 outputs" in lines[0], lines


def test_several_files_are_checked_in_one_call_and_any_problem_fails_it(tmp_path, capsys):
    good = str(site_files.example_config("amis"))
    bad = write(tmp_path, "bad", {"variables": [], "objective": {"pvs": {"s": "SIZE"}, "expression": "s"}})
    assert main(["config", "check", good, good]) == 0
    assert main(["config", "check", good, bad]) == 1
    out = capsys.readouterr().out
    assert f"{good}: ok" in out and f"{bad}: variables" in out
