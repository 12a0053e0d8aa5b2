"""Batch-time tensor transforms: uint8 to float, and optional augmentation.

Frames stay ``uint8`` in memory (four times smaller than float32); a batch is
converted just before the forward pass. Augmentation (``train.augment``) is
applied to training batches only, identically in CLL, SFL and DFL.
"""

from __future__ import annotations

import torch


def to_float(images_uint8: torch.Tensor) -> torch.Tensor:
    """Scale a ``uint8`` image batch to ``float32`` in [0, 1]."""
    assert images_uint8.dtype == torch.uint8, images_uint8.dtype
    return images_uint8.to(torch.float32).div_(255.0)


def augment(
    images_float: torch.Tensor,
    angles: torch.Tensor,
    generator: torch.Generator,
    *,
    flip: bool = False,
    brightness: float = 0.0,
    contrast: float = 0.0,
    shift: float = 0.0,
    shift_angle: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Randomly mirror, shift and re-light a float batch ``(N, C, H, W)``; inputs are not modified.

    Args:
        images_float: batch in [0, 1].
        angles: steering angles ``(N,)``; a mirrored frame's angle is negated,
            since a left curve seen in a mirror is a right curve.
        generator: the only source of randomness, so runs are reproducible.
        flip: mirror each frame left-right with probability 1/2.
        brightness: scale each frame by a factor drawn uniformly from
            ``[1 - brightness, 1 + brightness]``, then clip to [0, 1].
        contrast: stretch each frame about its own mean by a factor drawn
            uniformly from ``[1 - contrast, 1 + contrast]``, then clip.
        shift: move each frame sideways by a whole number of pixels drawn
            uniformly up to ``shift * W`` either way (edge pixels repeat).
        shift_angle: radians added to the angle per image width of shift to
            the right (the sign follows the data's steering convention).

    Returns:
        ``(images, angles)``, new tensors.
    """
    images = images_float.clone()
    angles = angles.clone()
    num, width = images.shape[0], images.shape[-1]
    if flip:
        mirror = torch.rand(num, generator=generator, device=images.device) < 0.5
        images = torch.where(mirror[:, None, None, None], images.flip(-1), images)
        angles = torch.where(mirror, -angles, angles)
    max_px = int(round(shift * width))
    if max_px > 0:
        px = torch.randint(-max_px, max_px + 1, (num,), generator=generator, device=images.device)
        cols = (torch.arange(width, device=images.device)[None, :] - px[:, None]).clamp_(0, width - 1)
        index = cols[:, None, None, :].expand_as(images)
        images = torch.gather(images, -1, index)
        angles = angles + px.to(angles.dtype) * (shift_angle / width)
    if brightness > 0.0:
        factor = 1.0 + (torch.rand(num, generator=generator, device=images.device) * 2.0 - 1.0) * brightness
        images.mul_(factor[:, None, None, None].to(images.dtype)).clamp_(0.0, 1.0)
    if contrast > 0.0:
        factor = 1.0 + (torch.rand(num, generator=generator, device=images.device) * 2.0 - 1.0) * contrast
        mean = images.mean(dim=(1, 2, 3), keepdim=True)
        images.sub_(mean).mul_(factor[:, None, None, None].to(images.dtype)).add_(mean).clamp_(0.0, 1.0)
    return images, angles
