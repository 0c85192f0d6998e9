"""EvalPath: the eval-mode shortcut through a network gives the network's own numbers."""

import torch
from torch import nn

from models.nn import EvalPath, MLPSpec, build_mlp

SPEC = MLPSpec(n_inputs=3, n_outputs=2, hidden=(8, 8, 8), dropout=0.5, dropout_after=(1, 2), output_activation="exp")


def _net() -> nn.Sequential:
    torch.manual_seed(0)
    return build_mlp(SPEC)


def test_in_eval_mode_it_gives_the_networks_values_and_gradients_exactly():
    net, z = _net().eval(), torch.randn(5, 3)
    path = EvalPath(net)
    za, zb = z.clone().requires_grad_(True), z.clone().requires_grad_(True)
    ya, yb = net(za), path(zb)
    assert torch.equal(ya, yb)
    ya.sum().backward()
    yb.sum().backward()
    assert torch.equal(za.grad, zb.grad)


def test_in_train_mode_its_dropout_acts():
    net, z = _net().train(), torch.randn(200, 3)
    torch.manual_seed(1)
    expected = net(z)
    torch.manual_seed(1)
    assert torch.equal(EvalPath(net)(z), expected)
    assert not torch.equal(expected, net.eval()(z))


def test_a_hooked_layer_or_another_module_gets_the_plain_call():
    net = _net().eval()
    calls = []
    net[0].register_forward_hook(lambda module, args, out: calls.append(out.shape))
    EvalPath(net)(torch.randn(4, 3))
    assert calls == [torch.Size([4, 8])]
    linear = nn.Linear(3, 2)
    z = torch.randn(4, 3)
    assert torch.equal(EvalPath(linear)(z), linear(z))
