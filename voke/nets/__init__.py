"""Networks: VGG-s-bn (the paper's Figure 2) and the torchvision zoo of its Table 2, by name."""

from voke.nets.registry import (
    REGISTRY,
    NetInfo,
    build_net,
    count_parameters,
    list_nets,
    net_info,
    parameter_table,
)

__all__ = [
    "REGISTRY",
    "NetInfo",
    "build_net",
    "count_parameters",
    "list_nets",
    "net_info",
    "parameter_table",
]
