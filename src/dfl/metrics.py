"""Steering-regression metrics and the paper's two trivial baselines.

RMSE is the paper's metric; EVA (explained variance, ``1 - Var(y - y_hat) /
Var(y)``) is DroNet's. The Constant baseline predicts the training mean for
every test frame; the Random baseline predicts training labels drawn at random.
Every function takes numpy arrays or torch tensors and returns a Python float.
"""

from __future__ import annotations

import numpy as np
import torch

from dfl.errors import DflError

ArrayLike = np.ndarray | torch.Tensor


def _as_array(values: ArrayLike) -> np.ndarray:
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    # float64 so a sum over many frames does not lose digits.
    return np.asarray(values, dtype=np.float64).reshape(-1)


def _pair(y: ArrayLike, y_hat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    y, y_hat = _as_array(y), _as_array(y_hat)
    if y.shape != y_hat.shape:
        raise DflError(f"{len(y)} targets but {len(y_hat)} predictions")
    if len(y) == 0:
        raise DflError("no targets to score")
    return y, y_hat


def rmse(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Root mean squared error between targets ``y`` and predictions ``y_hat``."""
    y, y_hat = _pair(y, y_hat)
    return float(np.sqrt(np.mean((y - y_hat) ** 2)))


def eva(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Explained variance ``1 - Var(y - y_hat) / Var(y)``; NaN when ``y`` is constant.

    1 is perfect; 0 is no better than the best constant; a constant offset
    in the predictions is not penalised (that is what RMSE is for).
    """
    y, y_hat = _pair(y, y_hat)
    var_y = float(np.var(y))
    if var_y == 0.0:
        return float("nan")
    return float(1.0 - np.var(y - y_hat) / var_y)


def constant_baseline(train_angles: ArrayLike, test_angles: ArrayLike) -> float:
    """Test RMSE of always predicting the training mean."""
    train, test = _as_array(train_angles), _as_array(test_angles)
    if len(train) == 0:
        raise DflError("no training angles for the constant baseline")
    return rmse(test, np.full_like(test, train.mean()))


def random_baseline(train_angles: ArrayLike, test_angles: ArrayLike, seed: int = 0) -> float:
    """Test RMSE of predicting training labels drawn uniformly with replacement."""
    train, test = _as_array(train_angles), _as_array(test_angles)
    if len(train) == 0:
        raise DflError("no training angles for the random baseline")
    predictions = np.random.default_rng(seed).choice(train, size=len(test), replace=True)
    return rmse(test, predictions)
