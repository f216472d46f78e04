"""Networks by name: VGG-s-bn and the torchvision zoo, each with the paper's parameter count."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from voke.nets.vgg_s_bn import VGGsBN
from voke.nets.zoo import ZOO_NAMES, build_zoo_net


@dataclass(frozen=True)
class NetInfo:
    """A registered network.

    Attributes:
        name: registry name (``vgg_s_bn``, ``resnet18``, ...).
        label: the name the paper's Table 2 uses.
        paper_params_m: parameter count in the paper's Table 2 (millions, 6 outputs), or None
            where the table gives none.
        builder: ``(output_size, dropout, in_channels, input_size) -> nn.Module``.
    """

    name: str
    label: str
    paper_params_m: float | None
    builder: Callable[[int, float, int, int], nn.Module]


def _zoo_builder(name: str) -> Callable[[int, float, int, int], nn.Module]:
    def build(output_size: int, dropout: float, in_channels: int, input_size: int) -> nn.Module:
        # the zoo networks pool adaptively: any input size works
        return build_zoo_net(name, output_size, dropout, in_channels)

    return build


_LABELS = {
    "vgg11": ("VGG11", 129.0),
    "vgg11_bn": ("VGG11-bn", None),
    "vgg13": ("VGG13", 128.0),
    "vgg13_bn": ("VGG13-bn", None),
    "resnet18": ("ResNet18", 11.2),
    "resnet34": ("ResNet34", 21.3),
    "resnet50": ("ResNet50", 23.5),
    "efficientnet_b0": ("EffNet-B0", 4.01),
    "efficientnet_b1": ("EffNet-B1", 6.52),
    "efficientnet_b3": ("EffNet-B3", 10.7),
    "efficientnet_b5": ("EffNet-B5", 28.4),
    "efficientnet_v2_s": ("EffNetV2-s", 20.2),
    "efficientnet_v2_m": ("EffNetV2-m", 52.9),
}

REGISTRY: dict[str, NetInfo] = {
    "vgg_s_bn": NetInfo(
        "vgg_s_bn",
        "VGG-s-bn",
        8.30,
        lambda output_size, dropout, in_channels, input_size: VGGsBN(
            output_size, dropout, in_channels, input_size
        ),
    ),
    **{name: NetInfo(name, *_LABELS[name], _zoo_builder(name)) for name in ZOO_NAMES},
}


def list_nets() -> list[str]:
    """Registered network names, VGG-s-bn first."""
    return list(REGISTRY)


def net_info(name: str) -> NetInfo:
    """The registry entry of ``name``; a KeyError listing the known names otherwise."""
    if name not in REGISTRY:
        raise KeyError(f"unknown network {name!r}; known: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def build_net(
    name: str, output_size: int, dropout: float = 0.5, in_channels: int = 2, input_size: int = 256
) -> nn.Module:
    """Build the untrained network ``name``.

    Args:
        name: a registry name (:func:`list_nets`).
        output_size: number of regression outputs.
        dropout: dropout probability of the head.
        in_channels: input channels (2: one mask per camera).
        input_size: edge of the square input masks, pixels (the paper's: 256).

    Returns:
        A module mapping (B, in_channels, input_size, input_size) float to (B, output_size).
    """
    if output_size < 1:
        raise ValueError(f"output_size must be >= 1, got {output_size}")
    if not 0 <= dropout < 1:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    return net_info(name).builder(output_size, dropout, in_channels, input_size)


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def parameter_table(output_size: int) -> list[dict]:
    """Every registered network's parameter count next to the paper's (``voke nets``).

    The networks are built on the ``meta`` device: no weights are allocated.

    Args:
        output_size: number of regression outputs.

    Returns:
        One row per network, in :func:`list_nets` order: ``name``, ``label`` (the paper's
        name), ``params``, ``params_m`` (millions), ``paper_params_m`` and ``diff_pct`` (ours
        over the paper's, percent; both None where the paper gives no count).
    """
    rows = []
    for name in list_nets():
        with torch.device("meta"):
            params = count_parameters(build_net(name, output_size))
        info = net_info(name)
        paper = info.paper_params_m
        rows.append(
            {
                "name": name,
                "label": info.label,
                "params": params,
                "params_m": params / 1e6,
                "paper_params_m": paper,
                "diff_pct": None if paper is None else 100 * (params / 1e6 / paper - 1),
            }
        )
    return rows
