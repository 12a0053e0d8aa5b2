"""DPASGD, the training rule of every silo: s local steps, then mix with in-neighbours.

At silo i, round after round::

    repeat s times:  theta_i <- theta_i - step(grad of the loss on a local minibatch)
    theta_i <- A[i][i] theta_i + sum_{j in N_in(i)} A[i][j] theta_j

The step is the local rule of ``train.algorithm`` (:mod:`dfl.optim`: Adam,
SGD with momentum, quasi-global momentum, gradient tracking).

:class:`LocalTrainer` is the first line (one silo's model, optimiser and
minibatch stream, no communication); :func:`run` is the loop, and the second
line is ``mixer.mix_``. The same :class:`LocalTrainer` drives the one-process
simulation in the tests and benchmarks, so both follow identical local steps.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from dfl.data import Frames, augment, to_float
from dfl.errors import DflError
from dfl.flat import FlatMessage, local_parameters
from dfl.optim import Schedule, make_rule
from dfl.privacy import DpSgd

if TYPE_CHECKING:
    from dfl.config import DpConfig

log = logging.getLogger(__name__)


class MinibatchSampler:
    """Endless minibatches: a fresh seeded permutation of the silo's frames each epoch."""

    def __init__(self, num_frames: int, batch_size: int, seed: int) -> None:
        assert num_frames > 0
        self.num_frames = num_frames
        self.batch_size = min(batch_size, num_frames)
        self.generator = torch.Generator().manual_seed(seed)
        self._order = torch.randperm(num_frames, generator=self.generator)
        self._pos = 0

    def next(self) -> torch.Tensor:
        if self._pos + self.batch_size > self.num_frames:
            self._order = torch.randperm(self.num_frames, generator=self.generator)
            self._pos = 0
        idx = self._order[self._pos : self._pos + self.batch_size]
        self._pos += self.batch_size
        return idx

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state(), "order": self._order.clone(), "pos": self._pos}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self._order = state["order"].clone()
        self._pos = int(state["pos"])


class LocalTrainer:
    """One silo's local steps: its model, its update rule, its frames, its randomness.

    Dropout draws from a generator state private to the silo (swapped in around
    each step), and augmentation from another, so several trainers in one
    process reproduce exactly what separate silo processes do.

    Args:
        model: The silo's model (its parameters may be views of a flat buffer).
        frames: The silo's training frames.
        batch_size: Minibatch size.
        lr: Peak learning rate (a float, or a :class:`dfl.optim.Schedule`).
        seed: Seeds the minibatch order, dropout and augmentation; give each silo its own.
        algorithm: The local rule, one of :data:`dfl.optim.ALGORITHMS`.
        message: The model's flat message (needed by ``qgm`` and ``gt``).
        momentum: Heavy-ball momentum of ``sgd``, ``qgm`` and local parameters.
        reset_state: ``adam``: clear the moments after every exchange.
        augment: Keyword arguments of :func:`dfl.data.augment`, or None for none.
        dp: ``train.dp``; when enabled, steps are DP-SGD (:mod:`dfl.privacy`: Poisson
            batches of expected size ``batch_size``, per-frame clipping, Gaussian noise).
    """

    def __init__(self, model: nn.Module, frames: Frames, *, batch_size: int, lr: float | Schedule, seed: int,
                 algorithm: str = "adam", message: FlatMessage | None = None, momentum: float = 0.9,
                 reset_state: bool = False, augment: dict | None = None, dp: DpConfig | None = None) -> None:
        self.model = model
        self.images = torch.from_numpy(np.require(frames.images, requirements=["C", "W"]))  # own, writable copy
        self.angles = torch.from_numpy(np.ascontiguousarray(frames.angles))
        self.dp = None
        if dp is not None and dp.enabled:
            self.dp = DpSgd.from_config(model, len(frames), dp, batch_size=batch_size, seed=seed)
        # DP-SGD's accountant assumes Poisson batches, so DP brings its own sampler
        self.sampler = self.dp.sampler if self.dp is not None else MinibatchSampler(len(frames), batch_size, seed)
        self.schedule = lr if isinstance(lr, Schedule) else Schedule(lr)
        self.rule = make_rule(algorithm, model, message, momentum=momentum, reset_state=reset_state)
        self.augment = {k: v for k, v in (augment or {}).items() if v} or None
        self.augment_rng = torch.Generator().manual_seed(seed + 104_729)
        self.steps = 0
        self.loss_fn = nn.MSELoss()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 7_919)
            self._rng_state = torch.get_rng_state()

    @classmethod
    def from_config(cls, model: nn.Module, frames: Frames, train, *, seed: int, total_steps: int,
                    message: FlatMessage | None = None, federated: bool = True) -> LocalTrainer:
        """A trainer set up as ``train`` (a :class:`dfl.config.TrainConfig`) says.

        Args:
            total_steps: Local steps of the whole run (the schedule's length).
            federated: False for CLL and SFL clients, where ``qgm`` and ``gt``
                have no exchange to work with: they train with ``sgd`` there.
        """
        algorithm = train.algorithm if federated or train.algorithm in ("adam", "sgd") else "sgd"
        schedule = Schedule(train.lr, total_steps=total_steps, warmup=train.warmup, decay=train.decay,
                            final=train.final_lr)
        return cls(model, frames, batch_size=train.batch_size, lr=schedule, seed=seed, algorithm=algorithm,
                   message=message, momentum=train.momentum, reset_state=train.optimizer_state == "reset",
                   augment=dataclasses.asdict(train.augment), dp=train.dp)

    @contextlib.contextmanager
    def _own_rng(self) -> Iterator[None]:
        outer = torch.get_rng_state()
        torch.set_rng_state(self._rng_state)
        try:
            yield
        finally:
            self._rng_state = torch.get_rng_state()
            torch.set_rng_state(outer)

    def begin_round(self) -> None:
        self.rule.begin_round()

    def end_round(self) -> None:
        """After the exchange (the rule may look at the mixed parameters)."""
        self.rule.end_round()

    def step(self) -> float:
        """One minibatch step; returns its loss (with DP, the batch's summed loss over the expected batch size)."""
        idx = self.sampler.next()
        x = to_float(self.images[idx])
        y = self.angles[idx]
        if self.augment:
            x, y = augment(x, y, self.augment_rng, **self.augment)
        self.model.train()
        with self._own_rng():
            self.model.zero_grad(set_to_none=True)
            if self.dp is None:
                batch_loss = self.loss_fn(self.model(x), y.unsqueeze(1))
                batch_loss.backward()
                loss = float(batch_loss.detach())
            else:
                loss = self.dp.backward(x, y)
            self.rule.step_(self.schedule.at(self.steps))
        self.steps += 1
        return loss

    def privacy_spent(self) -> float | None:
        """Epsilon spent on this silo's frames so far at ``train.dp.delta``; None without DP."""
        return self.dp.epsilon() if self.dp is not None else None

    def state_dict(self) -> dict:
        """Everything besides the shared parameters needed to continue bit for bit."""
        state = {
            "rule": self.rule.state_dict(),
            "sampler": self.sampler.state_dict(),
            "rng": self._rng_state.clone(),
            "augment_rng": self.augment_rng.get_state(),
            "steps": self.steps,
            "buffers": {k: v.clone() for k, v in self.model.named_buffers()},
            "local": [p.detach().clone() for p in local_parameters(self.model)],
        }
        if self.dp is not None:
            state["dp"] = self.dp.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        if ("dp" in state) != (self.dp is not None):
            raise DflError(f"cannot resume: the checkpoint was trained with train.dp.enabled {'dp' in state}, "
                           f"the config says {self.dp is not None}")
        if self.dp is not None:
            self.dp.load_state_dict(state["dp"])
        self.rule.load_state_dict(state["rule"])
        self.sampler.load_state_dict(state["sampler"])
        self._rng_state = state["rng"].clone()
        self.augment_rng.set_state(state["augment_rng"])
        self.steps = int(state["steps"])
        buffers = dict(self.model.named_buffers())
        with torch.no_grad():
            for k, v in state["buffers"].items():
                buffers[k].copy_(v)
            for p, v in zip(local_parameters(self.model), state["local"]):
                p.copy_(v)


@dataclass
class RoundResult:
    """What one silo did in one round, as written to its metrics file."""

    round: int
    loss: float
    compute_s: float
    compute_wall_s: float
    wait_s: float
    link_s: float
    bytes_sent: int
    bytes_received: int
    rejected: int
    slot_wait_s: float = 0.0  # waiting for a compute slot before the local steps (dfl.slots)


def run(trainer: LocalTrainer, mixer, links, *, local_steps: int, start_round: int, rounds: int,
        after_round: Callable[[RoundResult], None], slots=None) -> None:
    """Train rounds ``start_round .. rounds-1`` of DPASGD.

    Args:
        trainer: The silo's local steps.
        mixer: Its :class:`dfl.comm.Mixer` (``mix_`` exchanges and averages in place).
        links: Its :class:`dfl.links.LinkLayer` (clocks).
        local_steps: s.
        start_round: First round to run (after a resume, the one after the checkpoint).
        rounds: Total rounds of the run.
        after_round: Called after each round (metrics, evaluation, checkpoints).
        slots: The host's :class:`dfl.slots.ComputeSlots`, held for the local steps only; None: none.
    """
    for r in range(start_round, rounds):
        slot_wait_s = slots.acquire() if slots is not None else 0.0
        try:
            links.begin_compute()
            trainer.begin_round()
            losses = [trainer.step() for _ in range(local_steps)]
            compute_s, compute_wall_s = links.end_compute(local_steps)
        finally:
            if slots is not None:
                slots.release()

        stats = mixer.mix_(r, last=r == rounds - 1)
        trainer.end_round()

        after_round(RoundResult(r, float(np.mean(losses)), compute_s, compute_wall_s, stats.wait_s, stats.link_s,
                                stats.bytes_sent, stats.bytes_received, stats.rejected, slot_wait_s))
