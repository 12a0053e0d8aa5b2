"""Metrics against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dfl import metrics
from dfl.errors import DflError


def test_rmse_by_hand() -> None:
    # errors 1, -1, 2, 0 -> squares 1, 1, 4, 0 -> mean 1.5
    assert metrics.rmse([1.0, 2.0, 3.0, 4.0], [0.0, 3.0, 1.0, 4.0]) == pytest.approx(math.sqrt(1.5))
    assert metrics.rmse(np.zeros(3), np.zeros(3)) == 0.0


def test_eva_by_hand() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])  # Var = 1.25
    y_hat = np.array([1.5, 1.5, 3.5, 3.5])  # residuals .5 -.5 .5 -.5 -> Var = 0.25
    assert metrics.eva(y, y_hat) == pytest.approx(1 - 0.25 / 1.25)
    # A constant offset costs nothing in EVA.
    assert metrics.eva(y, y + 10.0) == pytest.approx(1.0)
    assert math.isnan(metrics.eva([2.0, 2.0], [1.0, 3.0]))


def test_accepts_tensors_and_returns_floats() -> None:
    y = torch.tensor([1.0, 2.0, 3.0, 4.0])
    y_hat = torch.tensor([[0.0], [3.0], [1.0], [4.0]], requires_grad=True)
    value = metrics.rmse(y, y_hat)
    assert type(value) is float and value == pytest.approx(math.sqrt(1.5))
    assert type(metrics.eva(y, y_hat)) is float


def test_constant_baseline_predicts_training_mean() -> None:
    train = [0.0, 0.2, 0.4]  # mean 0.2
    test = [0.2, 0.5, -0.1]  # errors 0, .3, -.3 -> MSE 0.06
    assert metrics.constant_baseline(train, test) == pytest.approx(math.sqrt(0.06))


def test_random_baseline_draws_training_labels() -> None:
    # One training label: every draw is it, so the result is exact.
    assert metrics.random_baseline([0.5], [0.0, 1.0], seed=3) == pytest.approx(0.5)
    rng = np.random.default_rng(0)
    train, test = rng.normal(0, 0.3, 20000), rng.normal(0, 0.3, 20000)
    # Independent draws from the same law: E[(a - b)^2] = 2 sigma^2.
    assert metrics.random_baseline(train, test, seed=1) == pytest.approx(0.3 * math.sqrt(2), rel=0.02)
    assert metrics.random_baseline(train, test, seed=1) == metrics.random_baseline(train, test, seed=1)


def test_mismatched_or_empty_inputs_are_refused() -> None:
    with pytest.raises(DflError, match="3 targets but 2 predictions"):
        metrics.rmse([1, 2, 3], [1, 2])
    with pytest.raises(DflError):
        metrics.constant_baseline([], [1.0])
