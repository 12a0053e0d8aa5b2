"""FADNet (Nguyen et al., "Deep Federated Learning for Autonomous Driving").

How each part of the paper's design maps to this module, for input
``(C, H, W)`` and backbone feature size ``d = 128 * h * w`` (6272 at 200x200):

- **Input normalisation**: a normalisation layer on the raw frames
  (``model.norm``). As ``BatchNorm2d(C)`` its running statistics and affine
  parameters describe the brightness and contrast of the frames it trained on;
  averaged over silos whose cameras differ they describe none of them, which is
  why a federation recalibrates them (``batch``), keeps them per silo
  (``local``) or uses ``GroupNorm``, which standardises every frame by itself
  (``group``; with one channel, each frame by its own mean and spread).
- **Backbone**: the same conv 5x5/2 + max-pool 3x3/2 + three residual blocks as
  DroNet (:class:`dfl.models.blocks.ResNet8`), then ReLU, flatten and, as in
  DroNet, dropout 0.5, giving ``z in R^d``.
- **FC layer -> ResBlock feature** ``f_s in R^d``: a dense ``d x d`` map would
  cost 39M parameters, two orders of magnitude above the paper's 317,729, so
  the FC is a diagonal affine map ``f_s = a * z + b_c``: one learnable scale
  per feature (``d`` values) and one bias per channel of the last block (128).
  A per-feature bias would buy nothing: ``f_c`` (below) is constant across the
  ``h * w`` positions of a channel, so the bias enters the output only through
  its per-channel sums.
- **GAP** on the output of each residual block (32, 64, 128 channels; the raw
  block output, before the next block's BN-ReLU), parameter-free as the paper
  requires.
- **Reaching dimension d** (the paper leaves this open): each GAP vector is
  repeated element-wise ``d / C_h`` times (``4hw``, ``2hw`` and ``hw`` for the
  32-, 64- and 128-channel blocks; integers for every input size because
  ``d = 128 * h * w``). In the channel-major order of ``z`` (index
  ``c * h * w + p``) feature ``i`` of channel ``c`` then meets GAP channel
  ``c // 4`` of block 1, ``c // 2`` of block 2 and ``c`` of block 3. Which
  channels meet is immaterial: hidden channels are interchangeable, so any
  fixed alignment is the same model up to a relabelling. Repetition adds no
  parameters and keeps ``f_c`` on the scale of the GAP outputs.
- **Accumulation** ``f_c = sum_h w_h f_h``: one learnable scalar per GAP input
  (3 parameters), initialised to 1/3 so ``f_c`` starts as their mean.
- **Aggregation** ``y = mean_d(f_s * f_c) + beta``: Hadamard product averaged
  over the ``d`` features, plus one scalar output bias so the model can fit a
  non-zero mean steering angle without distorting the features.

Trainable parameters: ``2C`` (input BN) + 308,384 (backbone) + ``d`` (FC
scale) + 128 (FC bias) + 3 (Accumulation) + 1 (output bias): 314,790 at
1x200x200, 0.93% below the paper's 317,729, and 309,030 at 1x64x64.

Initialisation: the FC scale is drawn from N(0, 1) like an ordinary FC weight;
the FC bias and ``beta`` start at zero. With ``a = 1`` all features would enter
with one sign and the first outputs sat near +3.6 at 200x200 (``z >= 0``);
random signs centre them near zero with a spread of a few tenths of a radian,
the scale of steering angles. No factor of a product starts at zero, so every
parameter gets a gradient from the first step.
"""

from __future__ import annotations

import torch
from torch import nn

from dfl.models.blocks import BLOCK_CHANNELS, ResNet8, backbone_spatial, make_norm


class FADNet(nn.Module):
    """FADNet steering regressor; maps ``(B, C, H, W)`` images to ``(B, 1)``.

    Args:
        input_shape: ``(channels, height, width)`` of the input frames.
        dropout: Dropout probability on the flattened backbone feature.
        norm: ``batch``, ``group`` or ``local`` (see :func:`dfl.models.blocks.make_norm`).
    """

    def __init__(self, input_shape: tuple[int, int, int], dropout: float = 0.5, norm: str = "batch") -> None:
        super().__init__()
        h, w = backbone_spatial(input_shape[1], input_shape[2])
        last = BLOCK_CHANNELS[-1]
        self.num_features = last * h * w
        self.norm = norm
        self.input_norm = make_norm(norm, input_shape[0])
        self.backbone = ResNet8(input_shape[0], norm)
        self.dropout = nn.Dropout(dropout)
        # Diagonal "FC": per-feature scale, per-channel bias (see module docstring).
        self.fc_scale = nn.Parameter(torch.randn(self.num_features))
        self.fc_bias = nn.Parameter(torch.zeros(last))
        self.fc_bias_repeat = h * w
        self.accumulation = nn.Parameter(torch.full((len(BLOCK_CHANNELS),), 1.0 / len(BLOCK_CHANNELS)))
        self.output_bias = nn.Parameter(torch.zeros(1))
        # How often each GAP value is repeated to reach d; fixed by the widths.
        self.gap_repeats = tuple(self.num_features // c for c in BLOCK_CHANNELS)

    @staticmethod
    def _repeat(v: torch.Tensor, times: int) -> torch.Tensor:
        """``(B, K) -> (B, K * times)``, each element repeated ``times`` in a row.

        Written as unsqueeze/expand/flatten rather than ``repeat_interleave``
        so that it traces to plain Expand/Reshape ops with a free batch size.
        """
        return v.unsqueeze(-1).expand(-1, -1, times).flatten(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        blocks = self.backbone(self.input_norm(x))
        z = self.dropout(torch.flatten(torch.relu(blocks[-1]), 1))
        bias = self.fc_bias.unsqueeze(0)
        f_s = self.fc_scale * z + self._repeat(bias, self.fc_bias_repeat)
        w = self.accumulation
        f_c = (
            w[0] * self._repeat(blocks[0].mean(dim=(2, 3)), self.gap_repeats[0])
            + w[1] * self._repeat(blocks[1].mean(dim=(2, 3)), self.gap_repeats[1])
            + w[2] * self._repeat(blocks[2].mean(dim=(2, 3)), self.gap_repeats[2])
        )
        return (f_s * f_c).mean(dim=1, keepdim=True) + self.output_bias
