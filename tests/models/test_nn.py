"""The surrogates' network: nn.Sequential's layers and state dict, dropout only while training."""

from __future__ import annotations

import torch
from torch import nn

from models.nn import MLPSpec, build_mlp

SPEC = MLPSpec(n_inputs=4, n_outputs=2, hidden=(16, 16, 8), dropout=0.5, dropout_after=(1, 2), output_activation="exp")


def test_in_eval_mode_it_computes_what_the_plain_sequential_computes_bit_for_bit():
    torch.manual_seed(0)
    net = build_mlp(SPEC).eval()
    plain = nn.Sequential(*net).eval()
    x = torch.randn(64, 4)
    assert net.state_dict().keys() == plain.state_dict().keys()
    assert torch.equal(net(x), plain(x))
    x.requires_grad_(True)
    (g,), (g_plain,) = torch.autograd.grad(net(x).sum(), x), torch.autograd.grad(plain(x).sum(), x)
    assert torch.equal(g, g_plain)


def test_in_training_mode_its_dropout_layers_act():
    torch.manual_seed(0)
    net = build_mlp(SPEC)
    x = torch.randn(64, 4)
    assert sum(isinstance(layer, nn.Dropout) for layer in net) == 2
    with torch.no_grad():
        train = net.train()(x)
        assert not torch.equal(train, net.eval()(x))
