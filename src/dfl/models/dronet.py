"""DroNet (Loquercio et al., 2018): ResNet-8 with one steering-angle output.

Layers: the shared ResNet-8 backbone (:mod:`dfl.models.blocks`), then ReLU,
flatten, dropout 0.5 and ``Linear(d, 1)``. DroNet's collision head is left out,
so at 1x200x200 (``d = 6272``) the model has exactly 314,657 trainable
parameters, the count the FADNet paper reports; at 1x64x64 (``d = 512``) it
has 308,897.
"""

from __future__ import annotations

import torch
from torch import nn

from dfl.models.blocks import ResNet8, feature_size


class DroNet(nn.Module):
    """ResNet-8 steering regressor; maps ``(B, C, H, W)`` images to ``(B, 1)``.

    Args:
        input_shape: ``(channels, height, width)`` of the input frames.
        dropout: Dropout probability before the output layer (DroNet: 0.5).
        norm: ``batch``, ``group`` or ``local`` (see :func:`dfl.models.blocks.make_norm`).
    """

    def __init__(self, input_shape: tuple[int, int, int], dropout: float = 0.5, norm: str = "batch") -> None:
        super().__init__()
        self.norm = norm
        self.backbone = ResNet8(input_shape[0], norm)
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Linear(feature_size(input_shape), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = self.backbone(x)[-1]
        z = torch.flatten(torch.relu(features), 1)
        return self.head(self.dropout(z))
