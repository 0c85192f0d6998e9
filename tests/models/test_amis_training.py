"""AMIS surrogate training: the quick run writes loadable models of the paper's shape, reproducibly."""

from __future__ import annotations

import json

import torch

from models import io
from models.amis import AMIS_INPUTS
from models.amis.training import EPOCH_VARIANTS, QUICK, SPEC, format_table, train_amis, tuning_log

NAMES = ["amis_14N", *(f"amis_14N_epochs_{e}" for e in EPOCH_VARIANTS)]


def test_quick_training_ships_loadable_models(tmp_path):
    results = train_amis(tmp_path, seed=3, quick=True, progress=False)

    assert set(results["models"]) == set(NAMES)
    for name in NAMES:
        model = io.load_model(tmp_path / name / "model.yaml")
        assert model.spec == SPEC and model.input_names == [c.name for c in AMIS_INPUTS]
        assert model.output_names == ["transmission"]
        meta = io.read_metadata(tmp_path / name / "model.yaml")
        assert meta["r_16O"] == results["models"][name]["r"] and meta["quick"] is True
        t = model(torch.rand(50, 5, dtype=torch.float64) * 100)
        assert ((t > 0) & (t < 1)).all()  # sigmoid output
    assert set(results["table"]) == {str(e) for e in EPOCH_VARIANTS}
    draws = {e: len(results["variants"][str(e)]) for e in EPOCH_VARIANTS}
    assert draws == {0: QUICK.untrained_restarts, 1: QUICK.restarts, 10: QUICK.restarts, 100: QUICK.restarts}
    assert json.loads((tmp_path / "amis_14N" / "accuracy.json").read_text())["table"] == json.loads(
        json.dumps(results["table"])
    )
    assert (tmp_path / "amis_14N" / "accuracy.png").stat().st_size > 10_000
    assert format_table(results).count("\n") == 1 + len(EPOCH_VARIANTS)

    again = train_amis(tmp_path / "again", seed=3, quick=True, progress=False)
    assert again["models"] == results["models"]  # same seed, same models


def test_tuning_log_spans_low_to_high_transmission():
    x, y = tuning_log("14N", 600, seed=0, n_particles=1000)
    assert x.shape == (600, 5) and y.shape == (600, 1)
    assert (x >= 0).all() and (x <= 100).all()
    assert (y < 0.02).float().mean() > 0.05 and y.max() > 0.5  # near-zero starts and tuned settings both
