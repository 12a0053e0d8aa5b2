"""The ResNet-8 backbone shared by DroNet and FADNet.

Both models run the same stem (conv 5x5/2 with 32 channels, max-pool 3x3/2) and
the same three residual blocks (32, 64, 128 channels); they differ only in what
they put in front of it and on top of it. Keeping the backbone here means the
two heads are compared on identical features.

Spatial sizes follow DroNet's Keras original (TF ``padding="same"`` for the
convolutions, ``"valid"`` for the max-pool). TF pads "same" stride-2 layers
asymmetrically; symmetric explicit padding of ``k // 2`` gives the same output
size, ``ceil(n / 2)``, for every input size ``n``, so the layers below use that:

    200 -> conv 5x5/2, pad 2 -> 100 -> max-pool 3x3/2 -> 49
        -> block 32 -> 25 -> block 64 -> 13 -> block 128 -> 7

and the flattened feature size is ``d = 128 * 7 * 7 = 6272`` at 1x200x200.
"""

from __future__ import annotations

import torch
from torch import nn

from dfl.errors import DflError

#: Normalisation layers a model can be built with (``model.norm``).
NORMS = ("batch", "group", "local")

#: Channels per group of the GroupNorm variant (the input layer, with fewer
#: channels, normalises all of them together).
GROUP_CHANNELS = 8

#: Channels of the stem and of the three residual blocks.
STEM_CHANNELS = 32
BLOCK_CHANNELS = (32, 64, 128)


def _half(n: int) -> int:
    """Output size of every stride-2 'same' layer here: ``ceil(n / 2)``."""
    return (n + 1) // 2


def _pool(n: int) -> int:
    """Output size of the 3x3/2 max-pool without padding."""
    return (n - 3) // 2 + 1


def backbone_spatial(height: int, width: int) -> tuple[int, int]:
    """Spatial size of the last residual block's output for an input image.

    Args:
        height: Input image height in pixels.
        width: Input image width in pixels.

    Returns:
        ``(h, w)`` of the 128-channel feature map; ``d = 128 * h * w``.

    Raises:
        DflError: If the image is too small for the stem's max-pool.
    """
    sizes = []
    for n in (height, width):
        m = _half(n)
        if m < 3:
            raise DflError(f"input size {height}x{width} is too small; need at least 5x5")
        m = _pool(m)
        for _ in BLOCK_CHANNELS:
            m = _half(m)
        sizes.append(m)
    return sizes[0], sizes[1]


def make_norm(norm: str, channels: int) -> nn.Module:
    """A normalisation layer over ``channels`` feature maps.

    ``batch`` and ``local`` are both ``BatchNorm2d``: they differ only in what
    the federation sends (``local`` keeps the layer's statistics and affine
    parameters on the silo, see :func:`is_local_parameter`). ``group`` is
    ``GroupNorm`` with groups of :data:`GROUP_CHANNELS` channels: it has the
    same affine parameters and no running statistics, so a model normalises a
    frame the same way in training, after averaging and in deployment.
    """
    if norm == "group":
        return nn.GroupNorm(max(1, channels // GROUP_CHANNELS), channels)
    if norm in ("batch", "local"):
        return nn.BatchNorm2d(channels)
    raise DflError(f"unknown normalisation {norm!r}; choose from {', '.join(NORMS)}")


def is_local_parameter(model: nn.Module, name: str) -> bool:
    """Whether parameter ``name`` stays on its silo (BatchNorm affine of a ``local``-norm model)."""
    if getattr(model, "norm", "batch") != "local":
        return False
    module = model.get_submodule(name.rsplit(".", 1)[0]) if "." in name else model
    return isinstance(module, nn.modules.batchnorm._BatchNorm)


def feature_size(input_shape: tuple[int, int, int]) -> int:
    """Flattened backbone feature size ``d`` for ``input_shape = (C, H, W)``."""
    h, w = backbone_spatial(input_shape[1], input_shape[2])
    return BLOCK_CHANNELS[-1] * h * w


class ResidualBlock(nn.Module):
    """DroNet's pre-activation residual block that halves the spatial size.

    Main path BN-ReLU-conv3x3/2-BN-ReLU-conv3x3; shortcut conv1x1/2. There is no
    activation after the sum: the next block (or the head) starts with one.
    """

    def __init__(self, in_channels: int, out_channels: int, norm: str = "batch") -> None:
        super().__init__()
        self.bn1 = make_norm(norm, in_channels)
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1)
        self.bn2 = make_norm(norm, out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, stride=1, padding=1)
        self.shortcut = nn.Conv2d(in_channels, out_channels, 1, stride=2, padding=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv1(torch.relu(self.bn1(x)))
        y = self.conv2(torch.relu(self.bn2(y)))
        return y + self.shortcut(x)


class ResNet8(nn.Module):
    """Stem plus three residual blocks; returns every block's output.

    FADNet pools all three block outputs, DroNet uses only the last, so the
    backbone hands back the tuple and lets the head choose.
    """

    def __init__(self, in_channels: int, norm: str = "batch") -> None:
        super().__init__()
        self.stem = nn.Conv2d(in_channels, STEM_CHANNELS, 5, stride=2, padding=2)
        self.pool = nn.MaxPool2d(3, stride=2)
        widths = (STEM_CHANNELS, *BLOCK_CHANNELS)
        self.block1 = ResidualBlock(widths[0], widths[1], norm)
        self.block2 = ResidualBlock(widths[1], widths[2], norm)
        self.block3 = ResidualBlock(widths[2], widths[3], norm)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He-normal convolutions with zero biases, as in DroNet's Keras model.

        PyTorch's default conv init has a sixth of He's variance; the features
        that reach the head (the last conv plus shortcut, never re-normalised)
        would start several times smaller than in the original.
        """
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.pool(self.stem(x))
        h1 = self.block1(x)
        h2 = self.block2(h1)
        h3 = self.block3(h2)
        return h1, h2, h3
