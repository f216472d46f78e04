"""The network registry: shapes, the paper's parameter counts, the head."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # triton (which torch._dynamo, torchvision and the optimizers import) crashes the process
    # when it is first loaded after MuJoCo created its Mesa EGL context (both bring their own
    # LLVM); loading it at collection, before any fixture renders, avoids that.
    import triton  # noqa: F401

import pytest
import torch

from voke.nets import build_net, count_parameters, list_nets, net_info
from voke.nets.vgg_s_bn import VGGsBN


def test_registry_lists_vgg_s_bn_and_table_2():
    names = list_nets()
    assert names[0] == "vgg_s_bn"
    for name in ("vgg11", "vgg11_bn", "vgg13", "vgg13_bn", "resnet18", "resnet34", "resnet50"):
        assert name in names
    for name in ("b0", "b1", "b3", "b5", "v2_s", "v2_m"):
        assert f"efficientnet_{name}" in names
    with pytest.raises(KeyError, match="unknown network 'alexnet'"):
        net_info("alexnet")


@pytest.mark.parametrize("name", [n for n in list_nets() if net_info(n).paper_params_m])
def test_parameter_counts_match_table_2(name):
    with torch.device("meta"):
        net = build_net(name, 6)
    params_m = count_parameters(net) / 1e6
    assert params_m == pytest.approx(net_info(name).paper_params_m, rel=0.02)


def test_vgg_s_bn_layout_is_figure_2():
    net = VGGsBN(9)
    convs = [m for m in net.features if isinstance(m, torch.nn.Conv2d)]
    norms = [m for m in net.features if isinstance(m, torch.nn.BatchNorm2d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [
        (2, 6), (6, 16), (16, 32), (32, 64), (64, 128)
    ]  # fmt: skip
    assert [n.num_features for n in norms] == [2, 6, 16, 32, 64]
    assert all(c.kernel_size == (3, 3) for c in convs)
    linears = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(8192, 1000), (1000, 9)]
    assert not any(isinstance(m, torch.nn.Softmax) for m in net.modules())


@pytest.mark.parametrize("name", ["vgg_s_bn", "resnet18", "efficientnet_b0"])
def test_forward_shape_and_dropout(name):
    torch.manual_seed(0)
    net = build_net(name, 6, dropout=0.25).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 2, 256, 256))
    assert out.shape == (2, 6) and torch.isfinite(out).all()
    drops = [m.p for m in net.modules() if isinstance(m, torch.nn.Dropout)]
    assert drops and all(p == 0.25 for p in drops)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="output_size"):
        build_net("vgg_s_bn", 0)
    with pytest.raises(ValueError, match="dropout"):
        build_net("vgg_s_bn", 6, dropout=1.0)


def test_cli_nets_json_lists_the_paper_counts(capsys):
    import json

    from voke.cli import main

    assert main(["nets", "--output-size", "6", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["vgg_s_bn"]["params_m"] == pytest.approx(8.30, rel=0.02)
    assert rows["resnet50"]["paper_params_m"] == 23.5
    assert all(abs(r["diff_pct"]) < 2 for r in rows.values() if r["diff_pct"] is not None)
    assert main(["nets", "--output-size", "9"]) == 0
    assert "vgg_s_bn" in capsys.readouterr().out
