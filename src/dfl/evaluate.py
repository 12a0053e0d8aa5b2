"""Evaluating a federation: the averaged model on the test set (the protocols are in ``dfl.protocols``).

``theta = sum(lambda_i theta_i) / sum(lambda_i)`` over the silos that take
part (``lambda_i`` in {0, 1}). BatchNorm running statistics never cross the
wire during training (only parameters do), and each silo's statistics describe its own
model on its own data, so averaging them does not describe the averaged model.
For evaluation the averaged model is recalibrated federatedly instead: every
silo runs it over a few batches of its own frames and reports the first and
second moments at each BatchNorm layer; their lambda-weighted mean gives the
statistics of the pooled data without pooling any frame. The collectives here run on their own process
group, outside the training exchange, and the caller takes their time off
both clocks.
"""

from __future__ import annotations

import copy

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
    for start in range(0, len(frames), batch_size):
        batch = torch.from_numpy(np.array(frames.images[start : start + batch_size]))  # frames may be a read-only map
        out.append(model(to_float(batch)).reshape(-1))
    return torch.cat(out).numpy()


def score(model: nn.Module, frames: Frames) -> dict[str, float]:
    pred = predict(model, frames)
    return {"rmse": metrics.rmse(frames.angles, pred), "eva": metrics.eva(frames.angles, pred)}


@torch.no_grad()
def federated_average(params: torch.Tensor, local: list[torch.Tensor], weight: float,
                      group: dist.ProcessGroup) -> tuple[torch.Tensor, list[torch.Tensor], float]:
    """All-reduce ``weight * theta_i`` (and the silo-local parameters) into the weighted mean.

    Returns:
        ``(theta, local, consensus)``: the averaged shared parameters, the
        averaged local parameters (for the global model only) and
        ``mean_i ||theta_i - theta||^2`` over all silos.
    """
    packed = torch.cat([params.reshape(-1)] + [t.detach().reshape(-1) for t in local] + [torch.ones(1)]) * weight
    dist.all_reduce(packed, group=group)
    packed /= packed[-1].clone()
    theta = packed[: params.numel()].clone()
    out, offset = [], params.numel()
    for t in local:
        out.append(packed[offset : offset + t.numel()].view_as(t).clone())
        offset += t.numel()
    gap = torch.tensor([float(torch.sum((params - theta) ** 2)), 1.0], dtype=torch.float64)
    dist.all_reduce(gap, group=group)
    return theta, out, float(gap[0] / gap[1])


def _batchnorms(model: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def has_batchnorm(model: nn.Module) -> bool:
    """Whether ``model`` keeps running statistics (not a GroupNorm model)."""
    return bool(_batchnorms(model))


@torch.no_grad()
def batchnorm_moments(model: nn.Module, frames: Frames, *, max_frames: int = 256, batch_size: int = 64) -> torch.Tensor:
    """First and second moments at every BatchNorm layer of ``model`` over (up to) ``max_frames`` frames.

    Returns one float64 vector (per layer: means, then mean squares) with a 1
    appended, so weighted sums over silos divide out by their last entry.
    The model's running statistics are overwritten; :func:`install_moments`
    sets them from such a vector.
    """
    bns = _batchnorms(model)
    saved = [bn.momentum for bn in bns]
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the batches below
    model.train()
    idx = np.linspace(0, len(frames) - 1, min(len(frames), max_frames)).astype(np.int64)
    images = torch.from_numpy(np.ascontiguousarray(frames.images[idx]))
    for start in range(0, len(idx), batch_size):
        model(to_float(images[start : start + batch_size]))
    for bn, momentum in zip(bns, saved):
        bn.momentum = momentum
    model.eval()
    moments = [t for bn in bns for t in (bn.running_mean, bn.running_var + bn.running_mean**2)]
    return torch.cat([t.reshape(-1).double() for t in moments] + [torch.ones(1, dtype=torch.float64)])


def moments_size(model: nn.Module) -> int:
    return sum(2 * bn.running_mean.numel() for bn in _batchnorms(model)) + 1


@torch.no_grad()
def install_moments(model: nn.Module, packed: torch.Tensor) -> None:
    """Set the BatchNorm statistics from a (weighted sum of) :func:`batchnorm_moments` vector(s)."""
    packed = packed / packed[-1]
    offset = 0
    for bn in _batchnorms(model):
        n = bn.running_mean.numel()
        mean, square = packed[offset : offset + n], packed[offset + n : offset + 2 * n]
        bn.running_mean.copy_(mean.to(bn.running_mean.dtype))
        bn.running_var.copy_((square - mean**2).clamp_min(0).to(bn.running_var.dtype))
        offset += 2 * n
    model.eval()


@torch.no_grad()
def recalibrate_batchnorm(model: nn.Module, frames: Frames | None, *, weight: float, group: dist.ProcessGroup,
                          max_frames: int = 256, batch_size: int = 64) -> None:
    """Set ``model``'s BatchNorm statistics to the weighted mean of every silo's moments.

    Args:
        model: The averaged model, the same on every rank.
        frames: This rank's training frames (None on a rank without data, e.g. an SFL server).
        weight: lambda_i; ranks with weight 0 (or no frames) contribute nothing.
        group: The evaluation process group.
        max_frames: Frames per silo used, evenly spaced through its data.
    """
    if not has_batchnorm(model):
        return
    if frames is not None and len(frames) and weight > 0:
        packed = batchnorm_moments(model, frames, max_frames=max_frames, batch_size=batch_size) * weight
    else:
        packed = torch.zeros(moments_size(model), dtype=torch.float64)
    dist.all_reduce(packed, group=group)
    install_moments(model, packed)


class Selection:
    """Which evaluated model a run delivers: the last one, or with ``data.validation`` the one whose RMSE on those
    held-out frames was lowest (the first such, on a tie). The test set plays no part in the choice.

    Args:
        validation: The validation frames, or None to deliver the last evaluation.
    """

    def __init__(self, validation: Frames | None) -> None:
        self.validation = validation
        self.best: tuple[dict, nn.Module] | None = None

    def offer(self, model: nn.Module, result: dict) -> None:
        """Score ``model`` on the validation frames into ``result`` (``val_rmse``, ``val_eva``); keep it if best."""
        if self.validation is None:
            return
        scored = score(model, self.validation)
        result["val_rmse"], result["val_eva"] = scored["rmse"], scored["eva"]
        if self.best is None or scored["rmse"] < self.best[0]["val_rmse"]:
            self.best = (dict(result), copy.deepcopy(model))

    @staticmethod
    def note(result: dict) -> str:
        """The validation RMSE for an evaluation's log line, or nothing where none was scored."""
        return f"  validation {result['val_rmse']:.4f}" if "val_rmse" in result else ""

    @staticmethod
    def round_note(summary: dict) -> str:
        """How a federation's summary (``chosen``'s evaluation and what it adds) was chosen, for its last log line."""
        if summary["selected_by"] != "validation":
            return ""
        return (f" at round {summary['round'] + 1}, the best of validation RMSE {summary['val_rmse']:.4f} "
                f"(last round {summary['final']['rmse']:.4f})")

    def chosen(self, last: dict, model: nn.Module) -> tuple[dict, nn.Module, dict]:
        """The delivered evaluation and model, and what the summary adds to say how they were chosen."""
        if self.best is None:
            return last, model, {"selected_by": "last"}
        result, best = self.best
        return result, best, {"selected_by": "validation", "final": last}
