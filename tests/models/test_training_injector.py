"""`heron train injector`: reproducible data and fits, the saved artifacts, and the shipped models' accuracy."""

from __future__ import annotations

import json

import pytest
import torch

from models.injector import INJECTOR_INPUTS, InjectorSimulator
from models.injector.channels import SIMULATION_STUDY_RANGES, objective_mm
from models.injector.landscape import box_inputs
from models.injector.training import INJECTOR_SPEC, new_surrogate
from models.io import load_model, shipped_path
from models.metrics import mae, pearson
from models.training.data import simulate, sobol_inputs, uniform_inputs
from models.training.fit import FitConfig, fit
from service.cli import build_parser


@pytest.fixture(autouse=True)
def one_thread():
    # the training loops are small-matrix work: on a shared 2-core box a second thread only contends
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_data_and_fit_are_reproducible_from_the_seed():
    x1, x2 = sobol_inputs(INJECTOR_INPUTS, 64, seed=3), sobol_inputs(INJECTOR_INPUTS, 64, seed=3)
    torch.testing.assert_close(x1, x2)
    assert not torch.equal(x1, sobol_inputs(INJECTOR_INPUTS, 64, seed=4))
    fixed = [i for i, c in enumerate(INJECTOR_INPUTS) if c.fixed]
    assert (x1[:, fixed] == torch.tensor([INJECTOR_INPUTS[i].low for i in fixed], dtype=torch.float64)).all()
    y = simulate(InjectorSimulator(), x1, progress=False)
    weights = []
    for _ in range(2):
        model = new_surrogate(y, seed=5)
        fit(model, x1, y, FitConfig(epochs=2, batch_size=16), progress=False)
        weights.append(torch.cat([p.flatten() for p in model.net.parameters()]))
    torch.testing.assert_close(weights[0], weights[1], rtol=0, atol=0)


def test_fit_learns():
    x = sobol_inputs(INJECTOR_INPUTS, 256, seed=0)
    y = simulate(InjectorSimulator(), x, progress=False)
    model = new_surrogate(y, seed=0)
    history = fit(model, x, y, FitConfig(epochs=20, batch_size=32), progress=False)
    assert history[-1] < 0.85 * history[0]  # measured 0.74–0.78 over initial-weight seeds 0–2


def test_state_dict_is_small():
    n = sum(p.numel() for p in new_surrogate(torch.ones(4, 5, dtype=torch.float64), 0).net.parameters())
    assert n * 4 < 1_000_000  # float32 bytes
    assert len(INJECTOR_SPEC.hidden) == 9 and max(INJECTOR_SPEC.hidden) == 300


def test_quick_train_command_writes_loadable_models_and_the_table(tmp_path, capsys):
    # through the real `heron` parser; not main(), whose logging set-up would bind to the captured stdout
    argv = ["train", "injector", "--quick", "--no-progress", "--out", str(tmp_path)]
    args = build_parser(argv).parse_args(argv)
    assert args._run(args) == 0
    printed = capsys.readouterr().out
    assert "| epochs | held-out r ± spread |" in printed and "study-box r ± spread" in printed
    report = json.loads((tmp_path / "injector" / "accuracy.json").read_text())
    assert [row["epochs"] for row in report["variants"]] == [0, 2]
    for row, target in zip(report["variants"], report["config"]["variant_target_r"]):
        # the restart nearest the paper's r on the study box ships, whatever its held-out r
        distance = [abs(restart["study_r"] - target) for restart in row["restarts"]]
        assert row["shipped_restart"] == distance.index(min(distance))
    assert (tmp_path / "injector" / "accuracy.md").read_text().startswith("# Injector surrogates")
    x = uniform_inputs(INJECTOR_INPUTS, 8, seed=9)
    for name in ("injector", "injector_epochs_0", "injector_epochs_2"):
        model = load_model(tmp_path / name / "model.yaml")
        assert model.input_names == [c.name for c in INJECTOR_INPUTS]
        assert model(x).shape == (8, 5)


def test_shipped_models_have_the_accuracy_their_table_claims():
    # a fresh held-out sample (a seed training never used); margins measured on it
    x = uniform_inputs(INJECTOR_INPUTS, 400, seed=12345)
    f = objective_mm(simulate(InjectorSimulator(), x, progress=False))
    r, err = {}, {}
    names = ("injector", "injector_epochs_0", "injector_epochs_1", "injector_epochs_2", "injector_epochs_10")
    for name in names:
        with torch.no_grad():
            predicted = objective_mm(load_model(shipped_path(name))(x))
        r[name], err[name] = pearson(predicted, f), mae(predicted, f)
    # measured: r 0.982 / -0.009 / 0.006 / 0.415 / 0.508, MAE 0.32 / 2.65 / 2.94 / 2.79 / 2.14 mm
    assert r["injector"] > 0.97 and err["injector"] < 0.5
    assert r["injector_epochs_0"] < r["injector_epochs_2"] < r["injector_epochs_10"] < 0.9
    assert err["injector_epochs_10"] > 3 * err["injector"]


def test_shipped_variants_have_the_papers_qualities_where_the_studies_use_them():
    # on the simulation study's box, against the full model (the studies' truth): a fresh sample
    x = box_inputs(SIMULATION_STUDY_RANGES, 10_000, seed=12345)
    with torch.no_grad():
        truth = objective_mm(load_model(shipped_path("injector"))(x))
        r = [pearson(objective_mm(load_model(shipped_path(f"injector_epochs_{e}"))(x)), truth) for e in (0, 1, 2, 10)]
    # measured: -0.130 / -0.013 / 0.384 / 0.558 (the paper's 1-, 2- and 10-epoch models: -0.13, 0.35, 0.69)
    assert r[0] < -0.05  # the anti-correlated prior the paper's studies need
    assert r[0] < r[1] < r[2] < r[3] < 0.8


def test_exp_output_keeps_sizes_positive_and_fits_their_logs():
    x = sobol_inputs(INJECTOR_INPUTS, 128, seed=1)
    y = simulate(InjectorSimulator(), x, progress=False)
    model = new_surrogate(y, seed=0)
    torch.testing.assert_close(model.output_offset, torch.zeros(5, dtype=torch.float64))
    # geometric-mean scale: log targets are centred, so an untrained net starts near the data
    torch.testing.assert_close(torch.log(y / model.output_scale).mean(0), torch.zeros(5, dtype=torch.float64))
    far = torch.tensor([c.high for c in INJECTOR_INPUTS], dtype=torch.float64) * 3  # way outside the box
    assert (model(far[None]) > 0).all()
