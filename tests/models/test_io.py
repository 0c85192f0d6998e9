"""Model I/O: Heron's state-dict format round-trips; other labs' lume-torch models load only when trusted."""

from __future__ import annotations

import pytest
import torch
import yaml
from botorch.models.transforms.input import AffineInputTransform
from lume_torch.models import TorchModel
from lume_torch.utils import deserialize_variables, variables_from_dict

from models import io
from models.base import Channel
from models.nn import MLPSpec
from models.surrogate import SurrogateModel
from tests import lab_model
from tests.lab_model import make_lab_model

INPUTS = [
    Channel(name="Q1:BCTRL", unit="A", low=-10.0, high=10.0, default=1.0, description="first quad"),
    Channel(name="Q2:BCTRL", unit="A", low=0.0, high=5.0, default=2.5),
    Channel(name="FIXED", unit="m", low=0.3, high=0.3, default=0.3),
]
OUTPUTS = [
    Channel(name="XRMS", unit="um", low=0.0, high=1000.0, default=100.0),
    Channel(name="YRMS", unit="um", low=0.0, high=1000.0, default=100.0),
]


def _surrogate(dtype: torch.dtype = torch.float32) -> SurrogateModel:
    torch.manual_seed(0)
    spec = MLPSpec(n_inputs=3, n_outputs=2, hidden=(8, 8), activation="elu", dropout=0.1, dropout_after=(1,))
    model = SurrogateModel(
        INPUTS,
        OUTPUTS,
        spec,
        input_offset=torch.tensor([0.0, 2.5, 0.3]),
        input_scale=torch.tensor([10.0, 2.5, 1.0]),
        output_offset=torch.tensor([100.0, 120.0]),
        output_scale=torch.tensor([50.0, 40.0]),
    )
    model.net.to(dtype)
    return model.eval()


def _x(n: int = 16) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    low = torch.tensor([c.low for c in INPUTS], dtype=torch.float64)
    high = torch.tensor([c.high for c in INPUTS], dtype=torch.float64)
    return low + (high - low) * torch.rand(n, 3, generator=g, dtype=torch.float64)


@pytest.fixture
def weights_only_loads(monkeypatch):
    """Fail any torch.load that could unpickle code, and record the files loaded."""
    real_load = torch.load
    loaded = []

    def guarded(f, *args, **kwargs):
        assert kwargs.get("weights_only") is True, f"torch.load({f}) without weights_only=True"
        loaded.append(str(f))
        return real_load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", guarded)
    return loaded


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_heron_round_trip_uses_state_dicts_only(tmp_path, dtype, weights_only_loads):
    model = _surrogate(dtype)
    path = io.save_model(model, tmp_path / "m", metadata={"epochs": 3, "r": 0.9})
    loaded = io.load_model(path)

    assert isinstance(loaded, SurrogateModel)
    assert loaded.inputs == model.inputs and loaded.outputs == model.outputs
    assert next(loaded.net.parameters()).dtype == dtype
    assert not loaded.training  # dropout off after loading
    assert not any(p.requires_grad for p in loaded.parameters())  # frozen, as a prior must be
    x = _x()
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    assert len(weights_only_loads) == 3  # network + two transformers, all weights_only
    assert io.read_metadata(path) == {"epochs": 3, "r": 0.9}


def test_heron_yaml_is_lume_torch_shaped(tmp_path):
    model = _surrogate()
    config = yaml.safe_load(io.save_model(model, tmp_path).read_text())

    assert config["model_class"] == "TorchModel"
    assert config["input_transformers"] == ["input_transformer.pt"]
    assert config["output_transformers"] == ["output_transformer.pt"]
    inputs, outputs = variables_from_dict(deserialize_variables(dict(config)))  # lume-torch's own parser
    assert [v.name for v in inputs] == model.input_names
    assert inputs[0].value_range == (-10.0, 10.0) and inputs[0].default_value == 1.0 and inputs[0].unit == "A"
    assert [v.name for v in outputs] == model.output_names
    # The transformer files are AffineInputTransform state dicts with Heron's offsets and scales.
    state = torch.load(tmp_path / "input_transformer.pt", weights_only=True)
    t = AffineInputTransform(3, coefficient=torch.ones(3), offset=torch.zeros(3))
    t.load_state_dict(state)
    torch.testing.assert_close(t.offset.double(), model.input_offset)
    torch.testing.assert_close(t.coefficient.double(), model.input_scale)


def test_to_lume_torch_evaluates_like_heron():
    model = _surrogate(torch.float64)
    lume = io.to_lume_torch(model)
    x = _x(5)
    out = lume.evaluate({name: x[:, i] for i, name in enumerate(model.input_names)})
    expected = model(x)
    for i, name in enumerate(model.output_names):
        torch.testing.assert_close(out[name].squeeze(-1), expected[:, i])


def _foreign_lume_model(tmp_path):
    """Another lab's model, made and dumped with lume-torch itself (pickled modules)."""
    from lume_torch.variables import TorchScalarVariable

    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(2, 6), torch.nn.Tanh(), torch.nn.Linear(6, 1))
    lume = TorchModel(
        model=net,
        input_variables=[
            TorchScalarVariable(name="QUAD:A", value_range=(-4.0, 4.0), default_value=1.0, unit="A"),
            TorchScalarVariable(name="QUAD:B", value_range=(0.0, 2.0), default_value=0.5, unit="A"),
        ],
        output_variables=[TorchScalarVariable(name="transmission", value_range=(0.0, 1.0), unit="")],
        input_transformers=[
            AffineInputTransform(2, coefficient=torch.tensor([4.0, 1.0]), offset=torch.tensor([0.0, 1.0]))
        ],
        output_transformers=[AffineInputTransform(1, coefficient=torch.tensor([0.5]), offset=torch.tensor([0.5]))],
    )
    path = tmp_path / "lab" / "model.yml"
    path.parent.mkdir()
    lume.dump(str(path))
    return lume, path


def test_pickled_lume_model_refused_without_trust(tmp_path, weights_only_loads):
    _, path = _foreign_lume_model(tmp_path)
    with pytest.raises(io.UntrustedModelError, match=r"not trusted: .*run any code.*--trust-model.*prior\.trust: true"):
        io.load_model(path)
    assert weights_only_loads == []  # refused before any file was opened


def test_trusted_lume_model_is_a_machine_model(tmp_path):
    lume, path = _foreign_lume_model(tmp_path)
    model = io.load_model(path, trust=True)

    assert isinstance(model, io.LumeTorchModel)
    assert not any(p.requires_grad for p in model.parameters())
    assert model.input_names == ["QUAD:A", "QUAD:B"] and model.output_names == ["transmission"]
    assert (model.inputs[0].unit, model.inputs[0].low, model.inputs[0].high, model.inputs[0].default) == ("A", -4, 4, 1)
    x = torch.tensor([[[0.5, 1.5], [-2.0, 0.1], [3.0, 1.9]]] * 2, dtype=torch.float64, requires_grad=True)  # 2x3x2
    y = model(x)
    assert y.shape == (2, 3, 1) and y.dtype == torch.float64
    expected = lume.evaluate({"QUAD:A": x[0, :, 0].detach(), "QUAD:B": x[0, :, 1].detach()})["transmission"]
    torch.testing.assert_close(y[0].detach(), expected)
    y.sum().backward()  # differentiable in its inputs, as a prior mean must be
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert model.evaluate({"QUAD:A": 0.5})["transmission"].shape == ()  # defaults fill QUAD:B


def test_exported_model_loads_back_only_when_trusted(tmp_path):
    model = _surrogate(torch.float64)
    path = io.export_lume_torch(model, tmp_path)
    with pytest.raises(io.UntrustedModelError):
        io.load_model(path)
    x = _x()
    torch.testing.assert_close(io.load_model(path, trust=True)(x), model(x))


def test_heron_yaml_pointing_at_a_pickle_is_not_unpickled(tmp_path):
    path = io.save_model(_surrogate(), tmp_path)
    torch.save(torch.nn.Linear(2, 2), tmp_path / "model.pt")  # a full pickled module instead of a state dict
    with pytest.raises(ValueError, match="model file .* weights_only=True"):
        io.load_model(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["heron"]["architecture"].update(hidden=[8, 9]), "do not fit the architecture"),
        (lambda c: c["heron"].update(format="heron-state-dict/9"), r"heron\.format: Input should be"),
        (lambda c: c.update(model_class="GPModel"), "model_class"),
        (lambda c: c.pop("output_variables"), "output_variables"),
        (lambda c: c["input_variables"]["Q1:BCTRL"].update(value_range=[5, -5]), r"input_variables\.Q1:BCTRL"),
        (lambda c: c.update(output_transformers=[]), "output_transformers"),
        (lambda c: c.update(precision="half"), "precision"),
    ],
)
def test_bad_model_yaml_names_the_field(tmp_path, edit, message):
    path = io.save_model(_surrogate(), tmp_path)
    config = yaml.safe_load(path.read_text())
    edit(config)
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match=message):
        io.load_model(path)


def test_missing_files_and_shipped_names(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.load_model(tmp_path / "nothing.yaml")
    path = io.save_model(_surrogate(), tmp_path)
    (tmp_path / "output_transformer.pt").unlink()
    with pytest.raises(FileNotFoundError, match="output_transformers"):
        io.load_model(path)
    with pytest.raises(ValueError, match="letters, digits"):
        io.shipped_path("../etc")
    assert io.shipped_path("amis_14N") == io.SHIPPED_DIR / "amis_14N" / "model.yaml"
    with pytest.raises(FileNotFoundError, match="no shipped model 'not_a_model'"):
        io.load_shipped("not_a_model")
    with pytest.raises(TypeError, match="SurrogateModel"):
        io.save_model(torch.nn.Linear(2, 2), tmp_path)


# --- defaults in range, read-only inputs -------------------------------------------------------


def test_a_default_outside_its_range_is_refused_on_save_and_on_load_naming_the_variable(tmp_path):
    model = _surrogate()
    bad = model.inputs[1].model_copy(update={"default": 7.5})  # model_copy skips validation, as a bug might
    model.inputs = (model.inputs[0], bad, model.inputs[2])
    with pytest.raises(ValueError, match=r"input_variables\.Q2:BCTRL: .*default 7\.5 is outside the range \[0\.0, 5"):
        io.save_model(model, tmp_path / "a")
    path = io.save_model(_surrogate(), tmp_path / "b")
    config = yaml.safe_load(path.read_text())
    config["output_variables"]["YRMS"]["default_value"] = -1.0
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    with pytest.raises(io.ModelFileError, match=r"output_variables\.YRMS: .*default -1\.0 is outside the range"):
        io.load_model(path)


def test_read_only_inputs_round_trip(tmp_path):
    model = _surrogate()
    model.inputs = (*model.inputs[:2], model.inputs[2].model_copy(update={"read_only": True}))
    path = io.save_model(model, tmp_path)
    assert yaml.safe_load(path.read_text())["input_variables"]["FIXED"]["read_only"] is True
    assert [c.read_only for c in io.load_model(path).inputs] == [False, False, True]


def test_update_variables_writes_a_copy_with_new_ranges_and_the_same_weights(tmp_path):
    model = _surrogate()
    path = io.save_model(model, tmp_path / "original")
    before = path.read_text()
    weights = (tmp_path / "original" / "model.pt").read_bytes()
    wider = INPUTS[0].model_copy(update={"low": -12.0, "description": "first quad, wider"})
    copy = io.update_variables(path, [wider, *INPUTS[1:], *OUTPUTS], tmp_path / "copy")
    assert path.read_text() == before  # the source (a shipped model, say) is left as it was
    loaded = io.load_model(copy)
    assert loaded.inputs[0].low == -12.0 and loaded.inputs[0].description == "first quad, wider"
    assert loaded.inputs[1:] == model.inputs[1:] and loaded.outputs == model.outputs
    assert (tmp_path / "copy" / "model.pt").read_bytes() == weights
    torch.testing.assert_close(loaded(_x()), model(_x()), rtol=0, atol=0)
    with pytest.raises(io.ModelFileError, match=r"input_variables \['FIXED'\] are not channels"):
        io.update_variables(path, [*INPUTS[:2], *OUTPUTS], tmp_path / "refused")
    assert not (tmp_path / "refused").exists()  # checked before anything is written


# --- Heron → lume-torch -----------------------------------------------------------------------


@pytest.mark.parametrize("name", io.shipped_names())
def test_lume_torch_loads_every_shipped_model_export_and_evaluates_as_heron(tmp_path, name):
    model = io.load_shipped(name)
    path = io.export_lume_torch(model, tmp_path)
    assert yaml.safe_load(path.read_text())["model"] == "model.jit"  # TorchScript: no Heron class needed
    lume = TorchModel(str(path))  # lume-torch's own loader, its own validation of every variable
    assert lume.input_names == model.input_names and lume.output_names == model.output_names
    g = torch.Generator().manual_seed(0)
    low = torch.tensor([c.low for c in model.inputs], dtype=torch.float64)
    high = torch.tensor([c.high for c in model.inputs], dtype=torch.float64)
    x = low + (high - low) * torch.rand(256, len(low), generator=g, dtype=torch.float64)
    out = lume.evaluate({n: x[:, i].to(lume.dtype) for i, n in enumerate(model.input_names)})
    got = torch.stack([out[n].squeeze(-1).to(torch.float64) for n in model.output_names], dim=-1)
    torch.testing.assert_close(got, model(x), rtol=1e-6, atol=0)


def test_export_refuses_what_is_not_a_heron_surrogate(tmp_path):
    with pytest.raises(TypeError, match="SurrogateModel"):
        io.export_lume_torch(torch.nn.Linear(2, 2), tmp_path)


# --- other labs' models: float32, read-only inputs, outputs without a range ------------------------


def test_a_float32_lab_model_with_read_only_inputs_and_unbounded_outputs_works(tmp_path):
    lume, path = make_lab_model(tmp_path / "lab")
    model = io.load_model(path, trust=True)
    assert model.input_names == [lab_model.Q1, lab_model.Q2, lab_model.GUN]
    assert [c.read_only for c in model.inputs] == [False, False, True]
    assert [c.unit for c in model.inputs] == ["A", "A", "MeV"]
    sigma = model.outputs[0]
    assert (sigma.name, sigma.low, sigma.high, sigma.unit) == (lab_model.SIGMA, -float("inf"), float("inf"), "mm")
    at_defaults = lume.evaluate({})  # lume-torch's own prediction at the defaults
    assert sigma.default == float(at_defaults[lab_model.SIGMA])  # no default in the file: the model's value
    x = torch.tensor([[1.0, -2.0, 5.0], [0.1, 0.2, 5.0]], dtype=torch.float64)  # Heron's float64 goes in
    y = model(x)
    assert y.dtype == torch.float64
    want = lume.evaluate({lab_model.Q1: x[:, 0].float(), lab_model.Q2: x[:, 1].float()})
    torch.testing.assert_close(y[:, 0], want[lab_model.SIGMA].squeeze(-1).double(), rtol=0, atol=0)


def test_trusted_folders_rule_covers_every_file_unpickled(tmp_path):
    _, path = make_lab_model(tmp_path / "lab")
    lab = path.parent
    assert isinstance(io.load_model(path, trust=True, trusted_folders=[lab]), io.LumeTorchModel)
    assert isinstance(io.load_model(path, trust=True, trusted_folders=[tmp_path]), io.LumeTorchModel)
    with pytest.raises(io.UntrustedModelError, match=r"prior\.trust is set, but no trusted model folder is given"):
        io.load_model(path, trust=True, trusted_folders=[])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with pytest.raises(io.UntrustedModelError, match=r"3 of the files .* outside the trusted .*elsewhere"):
        io.load_model(path, trust=True, trusted_folders=[elsewhere])
    # A YAML inside the trusted folder that names a transformer outside it (a symbolic link or ../) is refused.
    (elsewhere / "model.yaml").write_text(path.read_text().replace("model_config_input_transformers_0.pt",
                                                                   "../lab/model_config_input_transformers_0.pt"))
    for f in ("model_config_model.pt", "model_config_output_transformers_0.pt"):
        (elsewhere / f).symlink_to(lab / f)
    with pytest.raises(io.UntrustedModelError, match=r"3 of the files.*: model .*/lab/model_config_model\.pt; input"):
        io.load_model(elsewhere / "model.yaml", trust=True, trusted_folders=[elsewhere])
    with pytest.raises(io.UntrustedModelError, match="--trust-model"):
        io.load_model(path, trusted_folders=[lab])  # the folder alone is not trust either
