"""Local update rules of the DPASGD family, and the learning-rate schedule.

A silo's round is ``begin_round``, s local steps, the exchange, ``end_round``.
Each rule decides what one local step does with a minibatch gradient and what
happens around the exchange (``train.algorithm``):

- ``adam``: Adam on every parameter; its moments stay on the silo
  (``train.optimizer_state: local``) or are cleared after each exchange
  (``reset``). The original DPASGD setting.
- ``sgd``: SGD with heavy-ball momentum ``train.momentum``, buffers local
  (decentralised SGD with local momentum).
- ``qgm``: quasi-global momentum (Lin et al., ICML 2021). The step is heavy
  ball, but the momentum buffer is refreshed after each exchange from how far
  the *mixed* model moved over the round, ``(x_start - x_mixed) / sum(lr)``,
  so it tracks the federation's direction rather than the silo's own drift.
  No extra traffic.
- ``gt``: gradient tracking. The message carries a tracker ``y`` beside the
  parameters and both are averaged: ``x <- A (x - lr y)``,
  ``y <- A y + g_new - g_old``, so ``y`` follows the average gradient of all
  silos and a silo cannot drift toward its own optimum; with
  ``train.momentum`` > 0 the step is heavy ball on ``y``. Messages are twice
  as long, and the delay model counts that.

Shared parameters are the message's; silo-local ones (BatchNorm affine of a
``model.norm: local`` model) take plain heavy-ball steps under every rule but
``adam``. Nothing here communicates: the exchange is the mixer's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from dfl.flat import FlatMessage, local_parameters, shared_parameters

#: Values of ``train.algorithm``.
ALGORITHMS = ("adam", "sgd", "qgm", "gt")


@dataclass(frozen=True)
class Schedule:
    """Learning rate against the local step: linear warm-up, then constant or cosine decay.

    Args:
        lr: Peak learning rate.
        total_steps: Local steps of the whole run.
        warmup: Fraction of the run spent warming up linearly from ``lr / warmup_steps``.
        decay: ``constant`` or ``cosine`` (down to ``final * lr`` at the last step).
        final: Fraction of ``lr`` left at the end of a cosine decay.
    """

    lr: float
    total_steps: int = 1
    warmup: float = 0.0
    decay: str = "constant"
    final: float = 0.0

    def at(self, step: int) -> float:
        warm = int(round(self.warmup * self.total_steps))
        if step < warm:
            return self.lr * (step + 1) / warm
        if self.decay == "constant":
            return self.lr
        span = max(1, self.total_steps - warm - 1)
        progress = min(1.0, (step - warm) / span)
        return self.lr * (self.final + (1.0 - self.final) * 0.5 * (1.0 + math.cos(math.pi * progress)))


def _flat_grad(params: list[nn.Parameter], out: torch.Tensor) -> torch.Tensor:
    offset = 0
    for p in params:
        n = p.numel()
        if p.grad is None:
            out[offset : offset + n].zero_()
        else:
            out[offset : offset + n].copy_(p.grad.reshape(-1))
        offset += n
    return out


class Rule:
    """What a local step and the round boundary do to a silo's parameters."""

    def __init__(self, model: nn.Module, message: FlatMessage | None, *, momentum: float) -> None:
        self.model = model
        self.message = message
        self.momentum = momentum
        self.local = local_parameters(model)
        self._local_opt = torch.optim.SGD(self.local, lr=0.0, momentum=momentum) if self.local else None

    def step_(self, lr: float) -> None:
        """Apply this step's gradients (already in ``p.grad``) at learning rate ``lr``."""
        raise NotImplementedError

    def _step_local_(self, lr: float) -> None:
        if self._local_opt is not None:
            self._local_opt.param_groups[0]["lr"] = lr
            self._local_opt.step()

    def begin_round(self) -> None:
        """Before the round's local steps."""

    def end_round(self) -> None:
        """After the exchange has averaged the payload."""

    def state_dict(self) -> dict:
        return {"local": self._local_opt.state_dict() if self._local_opt is not None else {}}

    def load_state_dict(self, state: dict) -> None:
        if self._local_opt is not None:
            self._local_opt.load_state_dict(state["local"])


class TorchRule(Rule):
    """``adam`` and ``sgd``: a torch optimiser over every trainable parameter."""

    def __init__(self, model: nn.Module, message: FlatMessage | None, *, algorithm: str, momentum: float,
                 reset_state: bool = False) -> None:
        super().__init__(model, message, momentum=momentum)
        params = [p for p in model.parameters() if p.requires_grad]
        self._local_opt = None  # one optimiser covers the local parameters too
        if algorithm == "adam":
            self.optimizer = torch.optim.Adam(params, lr=0.0)
        else:
            self.optimizer = torch.optim.SGD(params, lr=0.0, momentum=momentum)
        self.reset_state = reset_state

    def step_(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()

    def end_round(self) -> None:
        if self.reset_state:
            self.optimizer.state.clear()

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])


class QuasiGlobalMomentum(Rule):
    """``qgm``: heavy ball whose buffer is refreshed from the mixed model's movement."""

    def __init__(self, model: nn.Module, message: FlatMessage, *, momentum: float) -> None:
        super().__init__(model, message, momentum=momentum)
        self.shared = shared_parameters(model)
        n = message.num_params
        self.buf = torch.zeros(n)  # m-hat
        self._grad = torch.zeros(n)
        self._start = torch.zeros(n)
        self._lr_sum = 0.0

    def begin_round(self) -> None:
        self._start.copy_(self.message.params)
        self._lr_sum = 0.0

    @torch.no_grad()
    def step_(self, lr: float) -> None:
        g = _flat_grad(self.shared, self._grad)
        g.add_(self.buf, alpha=self.momentum)
        self.message.params.sub_(g, alpha=lr)
        self._lr_sum += lr
        self._step_local_(lr)

    @torch.no_grad()
    def end_round(self) -> None:
        if self._lr_sum > 0:
            moved = self._start.sub_(self.message.params).div_(self._lr_sum)
            self.buf.mul_(self.momentum).add_(moved, alpha=1.0 - self.momentum)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "buf": self.buf.clone()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.buf.copy_(state["buf"])


class GradientTracking(Rule):
    """``gt``: steps along a tracker of the federation's average gradient, mixed with the parameters."""

    def __init__(self, model: nn.Module, message: FlatMessage, *, momentum: float) -> None:
        super().__init__(model, message, momentum=momentum)
        assert message.tracker is not None, "gradient tracking needs a message with copies=2"
        self.shared = shared_parameters(model)
        n = message.num_params
        self._grad = torch.zeros(n)
        self.last_grad = torch.zeros(n)
        self.buf = torch.zeros(n)  # heavy ball on the tracked direction
        self.started = False

    @torch.no_grad()
    def step_(self, lr: float) -> None:
        g = _flat_grad(self.shared, self._grad)
        y = self.message.tracker
        if self.started:
            y.add_(g).sub_(self.last_grad)
        else:
            y.copy_(g)
            self.started = True
        self.last_grad.copy_(g)
        if self.momentum:
            self.message.params.sub_(self.buf.mul_(self.momentum).add_(y), alpha=lr)
        else:
            self.message.params.sub_(y, alpha=lr)
        self._step_local_(lr)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "last_grad": self.last_grad.clone(), "buf": self.buf.clone(),
                "started": self.started}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.last_grad.copy_(state["last_grad"])
        self.buf.copy_(state["buf"])
        self.started = bool(state["started"])


def make_rule(algorithm: str, model: nn.Module, message: FlatMessage | None, *, momentum: float = 0.9,
              reset_state: bool = False) -> Rule:
    """The rule named ``algorithm`` (one of :data:`ALGORITHMS`) for one silo's model.

    ``qgm`` and ``gt`` work on the flat message (``gt`` needs ``copies=2``);
    ``adam`` and ``sgd`` need none, which is how CLL uses them.
    """
    if algorithm in ("adam", "sgd"):
        return TorchRule(model, message, algorithm=algorithm, momentum=momentum, reset_state=reset_state)
    if message is None:
        raise ValueError(f"train.algorithm {algorithm} needs the model flattened into a message")
    if algorithm == "qgm":
        return QuasiGlobalMomentum(model, message, momentum=momentum)
    if algorithm == "gt":
        return GradientTracking(model, message, momentum=momentum)
    raise ValueError(f"unknown train.algorithm {algorithm!r}; choose from {', '.join(ALGORITHMS)}")
