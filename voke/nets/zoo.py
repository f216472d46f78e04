"""The torchvision backbones of the paper's Table 2, adapted to VOKE's input and output.

Each network is built without pretrained weights, its first convolution takes ``in_channels``
(2: one mask per camera) instead of 3, and its classifier ends in a linear layer to the output
size (no softmax) after dropout with the configured probability.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

VGG_NAMES = ("vgg11", "vgg11_bn", "vgg13", "vgg13_bn")
RESNET_NAMES = ("resnet18", "resnet34", "resnet50")
EFFICIENTNET_NAMES = (
    "efficientnet_b0",
    "efficientnet_b1",
    "efficientnet_b3",
    "efficientnet_b5",
    "efficientnet_v2_s",
    "efficientnet_v2_m",
)
ZOO_NAMES = VGG_NAMES + RESNET_NAMES + EFFICIENTNET_NAMES


def _same_conv(conv: nn.Conv2d, in_channels: int) -> nn.Conv2d:
    """A fresh convolution like ``conv`` but with ``in_channels`` inputs."""
    return nn.Conv2d(
        in_channels,
        conv.out_channels,
        kernel_size=conv.kernel_size,
        stride=conv.stride,
        padding=conv.padding,
        dilation=conv.dilation,
        groups=1,
        bias=conv.bias is not None,
    )


def _adapt_vgg(net: nn.Module, output_size: int, dropout: float, in_channels: int) -> nn.Module:
    net.features[0] = _same_conv(net.features[0], in_channels)
    for i, layer in enumerate(net.classifier):
        if isinstance(layer, nn.Dropout):
            net.classifier[i] = nn.Dropout(dropout)
    net.classifier[-1] = nn.Linear(net.classifier[-1].in_features, output_size)
    return net


def _adapt_resnet(net: nn.Module, output_size: int, dropout: float, in_channels: int) -> nn.Module:
    net.conv1 = _same_conv(net.conv1, in_channels)
    net.fc = nn.Sequential(nn.Dropout(dropout), nn.Linear(net.fc.in_features, output_size))
    return net


def _adapt_efficientnet(
    net: nn.Module, output_size: int, dropout: float, in_channels: int
) -> nn.Module:
    stem = net.features[0][0]
    net.features[0][0] = _same_conv(stem, in_channels)
    linear = net.classifier[-1]
    net.classifier = nn.Sequential(nn.Dropout(dropout), nn.Linear(linear.in_features, output_size))
    return net


def _adapter(name: str) -> Callable[[nn.Module, int, float, int], nn.Module]:
    if name in VGG_NAMES:
        return _adapt_vgg
    if name in RESNET_NAMES:
        return _adapt_resnet
    return _adapt_efficientnet


def build_zoo_net(
    name: str, output_size: int, dropout: float = 0.5, in_channels: int = 2
) -> nn.Module:
    """Build torchvision's ``name`` (untrained) adapted to ``in_channels`` and ``output_size``.

    Raises:
        KeyError: ``name`` is not one of :data:`ZOO_NAMES`.
    """
    if name not in ZOO_NAMES:
        raise KeyError(f"unknown zoo network {name!r}; known: {', '.join(ZOO_NAMES)}")
    import torchvision.models as models

    net = getattr(models, name)(weights=None)
    return _adapter(name)(net, output_size, dropout, in_channels)
