"""Evaluating a federation: the averaged model on the test set.

``theta = sum(lambda_i theta_i) / sum(lambda_i)`` over the silos that take
part (``lambda_i`` in {0, 1}). BatchNorm running statistics never cross the
wire during training (only parameters do); for evaluation they are averaged
with the same weights, which gives the averaged model statistics of the
federation's data as a whole. The collectives here run on their own process
group, outside the training exchange, and the caller takes their time off
both clocks.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from dfl import metrics
from dfl.data import Frames, to_float


@torch.no_grad()
def predict(model: nn.Module, frames: Frames, batch_size: int = 256) -> np.ndarray:
    """Steering predictions of ``model`` (in eval mode) for every frame."""
    model.eval()
    out = []
    images = torch.from_numpy(np.ascontiguousarray(frames.images))
    for start in range(0, len(frames), batch_size):
        out.append(model(to_float(images[start : start + batch_size])).reshape(-1))
    return torch.cat(out).numpy()


def score(model: nn.Module, frames: Frames) -> dict[str, float]:
    pred = predict(model, frames)
    return {"rmse": metrics.rmse(frames.angles, pred), "eva": metrics.eva(frames.angles, pred)}


@torch.no_grad()
def federated_average(params: torch.Tensor, buffers: list[torch.Tensor], weight: float,
                      group: dist.ProcessGroup) -> tuple[torch.Tensor, list[torch.Tensor], float]:
    """All-reduce ``weight * theta_i`` (and float buffers) into the weighted mean.

    Returns:
        ``(theta, buffers, consensus)`` where consensus is
        ``mean_i ||theta_i - theta||^2`` over all silos.
    """
    floats = [b for b in buffers if b.is_floating_point()]
    packed = torch.cat([params.reshape(-1)] + [b.reshape(-1).float() for b in floats] + [torch.ones(1)]) * weight
    dist.all_reduce(packed, group=group)
    packed /= packed[-1].clone()
    theta = packed[: params.numel()].clone()
    out, offset = [], params.numel()
    for b in buffers:
        if b.is_floating_point():
            out.append(packed[offset : offset + b.numel()].view_as(b).to(b.dtype).clone())
            offset += b.numel()
        else:
            out.append(b.clone())  # counters such as num_batches_tracked stay local
    gap = torch.tensor([float(torch.sum((params - theta) ** 2)), 1.0], dtype=torch.float64)
    dist.all_reduce(gap, group=group)
    return theta, out, float(gap[0] / gap[1])
