"""`heron train injector`: reproducible data and fits, the saved artifacts, and the shipped models' accuracy."""

from __future__ import annotations

import json

import pytest
import torch

from models.injector import INJECTOR_INPUTS, InjectorSimulator
from models.injector.channels import THIRTEEN_D_RANGES, objective_mm
from models.injector.landscape import box_inputs
from models.injector.training import INJECTOR_SPEC, Checkpoint, InjectorTraining, new_surrogate, select_checkpoint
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


def test_quick_train_command_writes_loadable_models_and_the_tables(tmp_path, capsys):
    # through the real `heron` parser; not main(), whose logging set-up would bind to the captured stdout
    argv = ["train", "injector", "--quick", "--no-progress", "--out", str(tmp_path)]
    args = build_parser(argv).parse_args(argv)
    assert args._run(args) == 0
    printed = capsys.readouterr().out
    assert "# Injector surrogate: accuracy" in printed and "| injector_fair | 0.35 |" in printed
    report = json.loads((tmp_path / "injector" / "variants.json").read_text())
    assert [row["grade"] for row in report["variants"]] == ["poor", "fair", "good"]
    checkpoints = [Checkpoint(**c) for c in report["checkpoints"]]
    assert len(checkpoints) == 2 * 3  # restarts × the epoch grid
    for row in report["variants"]:  # the shipped checkpoint is the rule's, recomputed from the table
        assert Checkpoint(**row["shipped"]) == select_checkpoint(checkpoints, row["target_r"], 0.05)
    assert (tmp_path / "injector" / "accuracy.md").read_text().startswith("# Injector surrogate")
    x = uniform_inputs(INJECTOR_INPUTS, 8, seed=9)
    for name in ("injector", "injector_poor", "injector_fair", "injector_good"):
        model = load_model(tmp_path / name / "model.yaml")
        assert model.input_names == [c.name for c in INJECTOR_INPUTS]
        assert model(x).shape == (8, 5)


def _checkpoint(restart: int, epochs: int, box_r: float, box_mae: float) -> Checkpoint:
    return Checkpoint(restart=restart, epochs=epochs, r=box_r, mae=box_mae, box_r=box_r, box_mae=box_mae)


def test_the_variant_rule_takes_the_lowest_mae_within_the_r_tolerance_else_the_nearest_r():
    checkpoints = [
        _checkpoint(0, 10, 0.36, 2.0),
        _checkpoint(1, 40, 0.33, 1.6),  # within 0.05 of 0.35 and the most accurate: the rule's pick
        _checkpoint(2, 80, 0.30, 1.2),  # lower MAE, but its r is 0.05 off the target
        _checkpoint(3, 20, 0.34, 1.6),  # the same MAE as restart 1 in fewer epochs: the tie goes to it
    ]
    assert select_checkpoint(checkpoints, 0.35, 0.04) == checkpoints[3]
    assert select_checkpoint(checkpoints, 0.37, 0.015) == checkpoints[0]  # the only one within
    assert select_checkpoint(checkpoints, -0.13, 0.05) == checkpoints[2]  # none near: the nearest r


def test_shipped_models_have_the_accuracy_their_tables_claim():
    # a fresh held-out sample (a seed training never used); margins measured on it
    x = uniform_inputs(INJECTOR_INPUTS, 400, seed=12345)
    f = objective_mm(simulate(InjectorSimulator(), x, progress=False))
    r, err = {}, {}
    for name in ("injector", "injector_poor", "injector_fair", "injector_good"):
        with torch.no_grad():
            predicted = objective_mm(load_model(shipped_path(name))(x))
        r[name], err[name] = pearson(predicted, f), mae(predicted, f)
    # measured: r 0.982 / -0.049 / 0.347 / 0.697, MAE 0.32 / 2.79 / 2.29 / 1.48 mm
    assert r["injector"] > 0.97 and err["injector"] < 0.5
    assert r["injector_poor"] < 0 < r["injector_fair"] < r["injector_good"] < 0.9
    assert err["injector_good"] < err["injector_fair"] < err["injector_poor"]
    assert err["injector_good"] > 3 * err["injector"]


def test_shipped_variants_have_the_papers_r_where_the_studies_use_them():
    # on the 13-variable box, against the full model (the studies' truth): a fresh sample
    x, grades = box_inputs(THIRTEEN_D_RANGES, 10_000, seed=12345), InjectorTraining().variant_grades
    with torch.no_grad():
        truth = objective_mm(load_model(shipped_path("injector"))(x))
        r = {g: pearson(objective_mm(load_model(shipped_path(f"injector_{g}"))(x)), truth) for g in grades}
    # measured: -0.101 / 0.365 / 0.697; the paper's 1-, 2- and 10-epoch models: -0.13, 0.35, 0.69
    for grade, paper_r in grades.items():
        assert abs(r[grade] - paper_r) < 0.1, (grade, r[grade])


def test_exp_output_keeps_sizes_positive_and_fits_their_logs():
    x = sobol_inputs(INJECTOR_INPUTS, 128, seed=1)
    y = simulate(InjectorSimulator(), x, progress=False)
    model = new_surrogate(y, seed=0)
    torch.testing.assert_close(model.output_offset, torch.zeros(5, dtype=torch.float64))
    # geometric-mean scale: log targets are centred, so an untrained net starts near the data
    torch.testing.assert_close(torch.log(y / model.output_scale).mean(0), torch.zeros(5, dtype=torch.float64))
    far = torch.tensor([c.high for c in INJECTOR_INPUTS], dtype=torch.float64) * 3  # way outside the box
    assert (model(far[None]) > 0).all()
