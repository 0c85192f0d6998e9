"""MismatchedModel in-process, on a linear model whose outputs are easy to predict."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from models.mismatch import Mismatch, MismatchedModel, shipped_mismatches
from tests.service.machine.toy import Linear


def test_no_mismatch_is_the_model_itself():
    x = torch.tensor([[1.0, 2.0], [-3.0, 0.5]], dtype=torch.float64)
    assert torch.equal(MismatchedModel(Linear(), Mismatch())(x), Linear()(x))


def test_offsets_scales_and_drift_act_where_they_are_named():
    m = MismatchedModel(
        Linear(),
        Mismatch(
            input_offset={"a": 0.5},
            input_scale={"b": 2.0},
            input_drift={"a": 0.1},
            output_offset={"y1": -1.0},
            output_scale={"y0": 1.5},
            output_drift={"y0": 0.2},
        ),
    )
    x = torch.tensor([1.0, 2.0], dtype=torch.float64)
    # a' = 1 + 0.5, b' = 2·2: y0 = 1.5·(1.5 + 8), y1 = 3·1.5 − 1
    assert m(x).tolist() == pytest.approx([14.25, 3.5])
    m.advance(10.0)  # a' gains 1.0, y0 gains 2.0
    assert m(x).tolist() == pytest.approx([1.5 * (2.5 + 8) + 2.0, 3 * 2.5 - 1])
    m.reset()
    assert m(x).tolist() == pytest.approx([14.25, 3.5])


def test_it_stays_differentiable_for_use_as_a_prior():
    m = MismatchedModel(Linear(), Mismatch(input_scale={"a": 2.0}))
    x = torch.tensor([1.0, 2.0], dtype=torch.float64, requires_grad=True)
    m(x)[1].backward()
    assert x.grad.tolist() == [6.0, 0.0]


def test_unknown_channel_names_are_an_error_naming_the_field():
    with pytest.raises(ValueError, match=r"mismatch.output_scale: unknown channels \['sigma'\]"):
        MismatchedModel(Linear(), Mismatch(output_scale={"sigma": 2.0}))


@pytest.mark.parametrize(
    "data, field",
    [({"input_scale": {"a": 0.0}}, "input_scale"), ({"input_offset": {"a": float("nan")}}, "input_offset"),
     ({"input_offsets": {}}, "input_offsets")],
)
def test_bad_values_are_refused_naming_the_field(data, field):
    with pytest.raises(ValidationError, match=field):
        Mismatch.model_validate(data)


def test_loads_from_yaml(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("input_offset:\n  a: 0.25\noutput_drift:\n  y1: 1.0e-3\n")
    assert Mismatch.from_yaml(path) == Mismatch(input_offset={"a": 0.25}, output_drift={"y1": 1e-3})
    path.write_text("- 1\n")
    with pytest.raises(ValueError, match="expected a mapping"):
        Mismatch.from_yaml(path)


def test_advance_refuses_negative_time():
    with pytest.raises(ValueError, match="dt"):
        MismatchedModel(Linear(), Mismatch()).advance(-1.0)


def test_the_shipped_lcls_mismatches_load_and_name_injector_channels():
    from models.injector import INJECTOR_INPUTS, INJECTOR_OUTPUTS

    shipped = shipped_mismatches()
    assert sorted(shipped) == ["lcls_experiment", "lcls_mild"]
    for name, path in shipped.items():
        mismatch = Mismatch.load(name)
        assert mismatch == Mismatch.load(path)  # by name or by path, the same
        mismatch.check_names([c.name for c in INJECTOR_INPUTS], [c.name for c in INJECTOR_OUTPUTS])
        assert mismatch.input_offset, f"{name} offsets no input"


def test_a_mismatch_that_is_neither_a_file_nor_shipped_is_refused_naming_the_shipped_ones():
    refusal = r"'lcls_mid': no such file, nor a shipped mismatch \(lcls_experiment, lcls_mild\)$"
    with pytest.raises(ValueError, match=refusal):
        Mismatch.load("lcls_mid")
