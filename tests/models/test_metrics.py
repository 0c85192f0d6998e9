"""The one Pearson r, MAE and spread: the engine's, the training's and the benchmarks' measure of a prior."""

import numpy as np
import pytest
import scipy.stats
import torch

from models.metrics import mae, pearson, spread


def test_pearson_and_mae_take_sequences_arrays_and_tensors():
    a = torch.tensor([1.0, 2.0, 4.0])
    assert pearson(a, 3 * a + 1) == pytest.approx(1.0)
    assert pearson(a.numpy(), -a.numpy()) == pytest.approx(-1.0)
    assert mae([1.0, 2.0, 4.0], a + 0.5) == pytest.approx(0.5)
    rng = np.random.default_rng(0)
    m, y = rng.normal(size=50), rng.normal(size=50)
    assert pearson(m, y) == pytest.approx(scipy.stats.pearsonr(m, y).statistic, abs=1e-12)


def test_undefined_r_is_none():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert pearson(np.ones(4), y) is None and pearson(y, np.ones(4)) is None  # a constant side
    assert pearson([1.0, 2.0], [3.0, 5.0]) is None  # two points always lie on a line
    assert pearson([1.0, 2.0, 1.0, 2.0], [3.0, 5.0, 3.0, 5.0]) is None  # nor do two points seen twice
    # two settings measured again and again with noise: still two points of the prior, no r
    assert pearson([1.0, 2.0, 1.0, 2.0, 2.0], [3.0, 5.1, 2.9, 4.8, 5.05]) is None
    assert pearson([1.0, 2.0, 3.0], [3.0, 5.0, 4.0]) is not None
    assert mae([], []) is None
    with pytest.raises(ValueError, match="3 predictions for 2 observations"):
        pearson([1, 2, 3], [1, 2])


def test_spread_is_mean_and_sample_std():
    assert spread([1.0, 3.0]) == pytest.approx((2.0, 2**0.5))
    assert spread([1.0]) == (1.0, 0.0)
