"""VGG-s-bn, the paper's small network (Figure 2).

Five blocks of batch norm -> 3x3 convolution -> ReLU -> 2x2 max pooling with 2 -> 6 -> 16 -> 32
-> 64 -> 128 channels take the (2, 256, 256) mask pair to (128, 8, 8); flatten (8192), a fully
connected layer of 1000, ReLU, dropout, and a fully connected layer to the output size. No
softmax: the output is a regression target.
"""

from __future__ import annotations

import torch
from torch import nn

#: Channels after each of the five convolution blocks.
CHANNELS = (6, 16, 32, 64, 128)
HIDDEN = 1000


class VGGsBN(nn.Module):
    """The paper's VGG-s-bn.

    Args:
        output_size: number of regression outputs (3 per key point, or 2 per PCC section).
        dropout: dropout probability before the last layer.
        in_channels: input channels (one mask per camera).
        input_size: edge of the square input, pixels (a multiple of 32).
    """

    def __init__(
        self, output_size: int, dropout: float = 0.5, in_channels: int = 2, input_size: int = 256
    ) -> None:
        super().__init__()
        if input_size % 32:
            raise ValueError(
                f"VGG-s-bn needs an input edge that is a multiple of 32, got {input_size}"
            )
        layers: list[nn.Module] = []
        c_in = in_channels
        for c_out in CHANNELS:
            layers += [
                nn.BatchNorm2d(c_in),
                nn.Conv2d(c_in, c_out, kernel_size=3, padding=1),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(2),
            ]
            c_in = c_out
        self.features = nn.Sequential(*layers)
        flat = CHANNELS[-1] * (input_size // 32) ** 2
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(flat, HIDDEN),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(HIDDEN, output_size),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) float -> (B, output_size)."""
        return self.head(self.features(x))
