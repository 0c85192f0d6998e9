"""`heron models list | export | update-channels`."""

from __future__ import annotations

import pytest
import structlog
import torch
from lume_torch.models import TorchModel

from models import io
from service.cli import main
from tests.lab_model import make_lab_model


@pytest.fixture(autouse=True)
def _unconfigured_logging():
    yield  # `main` points structlog at this test's captured stderr, which is closed after the test
    structlog.reset_defaults()


def test_list_names_every_shipped_model(capsys):
    assert main(["models", "list"]) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert sorted(rows) == io.shipped_names()
    assert "16 inputs  5 outputs  single" in rows["injector"]


def test_export_writes_heron_format_by_default_and_lume_torch_on_request(tmp_path, capsys):
    assert main(["models", "export", "amis_14N", str(tmp_path / "heron")]) == 0
    copy = io.load_model(tmp_path / "heron" / "model.yaml")  # state dicts: no trust needed
    assert io.read_metadata(tmp_path / "heron" / "model.yaml") == io.read_metadata(io.shipped_path("amis_14N"))
    assert main(["models", "export", "amis_14N", str(tmp_path / "lume"), "--lume-torch"]) == 0
    assert str(tmp_path / "lume" / "model.yaml") in capsys.readouterr().out
    lume = TorchModel(str(tmp_path / "lume" / "model.yaml"))
    x = torch.full((1, 5), 50.0, dtype=torch.float64)
    out = lume.evaluate({n: x[:, i].float() for i, n in enumerate(copy.input_names)})
    assert float(out["transmission"]) == float(copy(x)[0, 0])


def test_export_of_a_model_that_is_not_herons_is_one_line(tmp_path, capsys):
    _, path = make_lab_model(tmp_path / "lab")
    assert main(["models", "export", str(path), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("heron models export: not trusted:"), err


def test_update_channels_refuses_a_machine_whose_channels_differ(capsys):
    before = io.shipped_path("amis_14N").read_text()
    assert main(["models", "update-channels", "amis_14N", "--machine", "injector"]) == 2
    assert "are not channels of the machine" in capsys.readouterr().err
    assert io.shipped_path("amis_14N").read_text() == before  # checked before anything is written
