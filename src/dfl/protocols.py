"""Evaluation protocols of a federation, side by side.

- ``global`` (``rmse``, ``eva``): one model for everybody, scored on the whole
  test set; what the paper reports. The shared parameters are averaged over
  the silos with lambda_i = 1 (silo-local parameters too, for this model
  only), and BatchNorm statistics are recalibrated from every such silo's
  moments (means and mean squares per layer, never frames).
- ``per_silo`` (``per_silo_rmse``, ``per_silo_eva``): the model each silo
  deploys, the averaged shared parameters with the silo's own normalisation
  (its own local parameters, BatchNorm statistics from its own training
  frames), scored on the test frames of the silo's own domain; pooled over all
  silos' frames. Needs a map from test frames to domains (``eval.domains``);
  absent otherwise.
- ``local`` (``local_rmse``): each silo's own current model, as it stands
  between exchanges, on the whole test set; the mean over silos.

``consensus`` is ``mean_i ||theta_i - theta||^2`` over the shared parameters.
:func:`evaluate_local` computes all of them for models held in one process
(the simulation, SFL's server); :mod:`dfl.silo` computes the same over
collectives.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from dfl import metrics
from dfl.data import Frames
from dfl.data.synth import DOMAINS_FILE
from dfl.errors import DflError
from dfl.evaluate import batchnorm_moments, has_batchnorm, install_moments, predict, score
from dfl.flat import local_parameters, shared_parameters


def sequence_names(frames: Frames, idx: np.ndarray | None = None) -> set[str]:
    """Names of the sequences (groups) that ``frames`` (or its rows ``idx``) come from."""
    groups = frames.groups if idx is None else frames.groups[idx]
    return {frames.group_names[g] for g in np.unique(groups)}


def domain_indices(cfg, test: Frames, silo_sequences: list[set[str]]) -> list[np.ndarray] | None:
    """Each silo's test frames for the per-silo protocol (indices into ``test``), or None.

    ``silo_sequences[i]`` names silo i's training sequences (:func:`sequence_names`).

    A test frame belongs to silo i when its domain (the training sequence whose
    conditions it was recorded under) is one of silo i's sequences. Domains
    come from ``eval.domains``: ``auto`` reads ``domains.txt`` beside a test
    experiment's images (the synthetic world writes it), a mapping names the
    training sequence of each test sequence, ``none`` turns the protocol off.
    """
    spec = cfg.eval.domains
    if spec == "none":
        return None
    names = np.array(test.group_names, dtype=object)[test.groups]
    domain = np.full(len(test), None, dtype=object)
    if isinstance(spec, dict):
        unknown = sorted(set(spec) - set(test.group_names))
        if unknown:
            raise DflError(f"eval.domains names test sequence '{unknown[0]}', which {test.source} does not have")
        for group, training in spec.items():
            domain[names == group] = training
    else:
        for g, group in enumerate(test.group_names):
            path = Path(test.source) / group / DOMAINS_FILE
            rows = np.flatnonzero(test.groups == g)
            if not path.is_file():
                continue
            listed = path.read_text().split()
            if len(listed) != len(rows):
                raise DflError(f"{path}: lists {len(listed)} domains for {len(rows)} frames")
            domain[rows] = listed
    if all(d is None for d in domain):
        return None
    return [np.flatnonzero([d in own for d in domain]) for own in silo_sequences]


def shared_vector(model: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in shared_parameters(model)])


@torch.no_grad()
def assemble(cfg, shared: torch.Tensor, local: list[torch.Tensor]) -> nn.Module:
    """A fresh model of ``cfg``'s kind holding ``shared`` and ``local`` parameters (in eval mode)."""
    from dfl.models import build

    model = build(cfg.model.name, (cfg.data.channels, cfg.data.input_size, cfg.data.input_size), cfg.model.norm)
    offset = 0
    for p in shared_parameters(model):
        p.copy_(shared[offset : offset + p.numel()].view_as(p))
        offset += p.numel()
    for p, v in zip(local_parameters(model), local):
        p.copy_(v)
    return model.eval()


def residual_sums(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """``[n, sum r, sum r^2, sum y, sum y^2]`` of residuals r = y - pred: enough to pool RMSE and EVA."""
    y, r = np.asarray(y, np.float64), np.asarray(y, np.float64) - np.asarray(pred, np.float64)
    return np.array([len(y), r.sum(), (r**2).sum(), y.sum(), (y**2).sum()])


def from_sums(sums: np.ndarray) -> tuple[float, float]:
    """``(rmse, eva)`` from pooled :func:`residual_sums`."""
    n, sr, sr2, sy, sy2 = (float(v) for v in sums)
    var_r, var_y = sr2 / n - (sr / n) ** 2, sy2 / n - (sy / n) ** 2
    return float(np.sqrt(sr2 / n)), (float("nan") if var_y <= 0 else 1.0 - var_r / var_y)


def deployed_model(cfg, theta: torch.Tensor, local: list[torch.Tensor], frames: Frames) -> nn.Module:
    """What a silo deploys: shared parameters ``theta``, its own local ones, BatchNorm statistics of its ``frames``."""
    model = assemble(cfg, theta, local)
    if has_batchnorm(model):
        install_moments(model, batchnorm_moments(model, frames))
    return model


def evaluate_local(models: list[nn.Module], frames: list[Frames], test: Frames, domains: list[np.ndarray] | None,
                   cfg, weights: list[float] | None = None) -> tuple[dict, nn.Module]:
    """Every protocol for silo models held in one process (see the module docstring).

    Returns:
        ``(metrics, averaged model)``; the model is the global protocol's.
    """
    weights = weights or [1.0 if cfg.eval.silos is None or i in cfg.eval.silos else 0.0 for i in range(len(models))]
    w = torch.tensor(weights, dtype=torch.float32)
    xs = torch.stack([shared_vector(m) for m in models])
    theta = (w[:, None] * xs).sum(0) / w.sum()
    consensus = float(((xs - theta) ** 2).sum(1).mean())
    locals_ = [local_parameters(m) for m in models]
    local_avg = [sum(wi * ps[k].detach() for wi, ps in zip(weights, locals_)) / float(w.sum())
                 for k in range(len(locals_[0]))]
    averaged = assemble(cfg, theta, local_avg)
    if has_batchnorm(averaged):
        packed = sum(wi * batchnorm_moments(averaged, f) for wi, f in zip(weights, frames) if wi > 0)
        install_moments(averaged, packed)
    out = {**score(averaged, test), "consensus": consensus}
    if domains is not None:
        sums = np.zeros(5)
        for i, idx in enumerate(domains):
            if not len(idx):
                continue
            own = deployed_model(cfg, theta, [p.detach() for p in locals_[i]], frames[i])
            sums += residual_sums(test.angles[idx], predict(own, test.subset(idx)))
        out["per_silo_rmse"], out["per_silo_eva"] = from_sums(sums)
    out["local_rmse"] = float(np.mean([metrics.rmse(test.angles, predict(m, test)) for m in models]))
    for m in models:
        m.train()
    return out, averaged
