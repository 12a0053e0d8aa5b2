"""Differentially private local steps (``train.dp``): DP-SGD with opacus' accountant.

With ``train.dp.enabled`` a silo's local step is DP-SGD (Abadi et al., 2016)
instead of a plain minibatch gradient:

1. **Poisson subsampling** (:class:`PoissonSampler`): every frame of the silo
   enters the step's batch independently with probability
   ``q = batch_size / num_frames``, the sampling the RDP accountant assumes. A
   batch may be empty; the step then adds noise only.
2. **Per-sample gradients** of the MSE loss, by ``torch.func`` (``vmap`` of
   ``grad`` over a ``functional_call`` of the whole model, each frame with its
   own dropout mask). opacus' hooks cannot serve FADNet: parameters of its own
   (``fc_scale``, ``accumulation``, ...) make opacus recompute the whole model
   under ``vmap``, which refuses dropout, and would redraw the dropout masks.
3. **Clipping** of each frame's gradient, over all parameters jointly, to L2
   norm ``C = max_grad_norm`` (factor ``min(1, C / (norm + 1e-6))``, as opacus).
4. **Noise**: the clipped gradients are summed, ``N(0, (sigma C)^2)`` is added
   to every coordinate and the sum is divided by the *expected* batch size
   ``q N`` (a divisor that depends on the batch would leak its size). The result
   goes into ``p.grad``, so the rule of ``train.algorithm`` steps as usual, and
   everything after (Adam's moments, mixing, gradient tracking) is
   post-processing that spends no privacy.
5. **Accounting**: opacus' :class:`~opacus.accountants.RDPAccountant` counts
   the steps at ``(sigma, q)`` and converts to epsilon at ``train.dp.delta``:
   the (epsilon, delta) guarantee of one silo's frames, per frame, against
   anyone who sees every message the silo sends.

opacus also vets the model (:func:`check_model`, its ``ModuleValidator``):
BatchNorm is refused, as its batch statistics mix frames. opacus is imported
only here and only when DP is on, so the core runs without it.

Sampling and noise draw from seeded generators kept in the trainer's state, so
a resumed run continues bit for bit. They are not cryptographically secure:
the guarantee holds against an observer who does not know the seed.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.func import functional_call, grad_and_value, vmap

from dfl.errors import DflError

#: Offset of the noise generator's seed from the trainer's (primes, like the trainer's other offsets).
NOISE_SEED_OFFSET = 15_485_863

#: Added to the per-sample norms before dividing, as opacus does, so a zero gradient does not divide by zero.
CLIP_EPS = 1e-6


def _opacus_parts() -> tuple[type, type]:
    """opacus' ``RDPAccountant`` and ``ModuleValidator``, or a one-line :class:`DflError` without opacus."""
    try:
        # ``from opacus import`` imports the package first, so it fails even where submodules were imported before
        from opacus import accountants, validators
    except ImportError:
        raise DflError("train.dp needs opacus, which is not installed: pip install 'dfl[privacy]' "
                       "(or pip install opacus)") from None
    return accountants.RDPAccountant, validators.ModuleValidator


def check_model(model: nn.Module) -> None:
    """Refuse a model opacus' ``ModuleValidator`` rejects (BatchNorm layers), naming its layers.

    Raises:
        DflError: On one line, listing the refused layers and opacus' reason.
    """
    _, validator = _opacus_parts()
    refused, reasons = [], []
    for name, module in model.named_modules():
        check = validator.VALIDATORS.get(type(module))
        errors = check(module) if check is not None else []
        if errors:
            refused.append(f"{name or 'the model'} ({type(module).__name__})")
            reasons.append(str(errors[0]).split(". ")[0])
    if refused:
        shown = ", ".join(refused[:3]) + (f" and {len(refused) - 3} more" if len(refused) > 3 else "")
        raise DflError(f"train.dp cannot train this model: opacus refuses {shown}: {reasons[0]}; "
                       "build it with model.norm group")


class PoissonSampler:
    """Poisson minibatches: each frame joins a step's batch independently with probability ``q``.

    A drop-in for :class:`dfl.dpasgd.MinibatchSampler` (``next``, ``state_dict``).

    Args:
        num_frames: Frames of the silo (N).
        batch_size: The expected batch size; ``q = min(1, batch_size / N)``.
        seed: Seeds the draws.
    """

    def __init__(self, num_frames: int, batch_size: int, seed: int) -> None:
        assert num_frames > 0
        self.num_frames = num_frames
        self.batch_size = min(batch_size, num_frames)  # the expected size, q N
        self.sample_rate = self.batch_size / num_frames
        self.generator = torch.Generator().manual_seed(seed)

    def next(self) -> torch.Tensor:
        """Indices of this step's frames (possibly none), in increasing order."""
        # torch.rand is in [0, 1), so q = 1 takes every frame
        keep = torch.rand(self.num_frames, generator=self.generator) < self.sample_rate
        return keep.nonzero().squeeze(1)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


def _squared_error(out: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The MSE loss of one frame (the per-sample term of ``nn.MSELoss``)."""
    return (out.reshape(()) - y) ** 2


class PrivateGradient:
    """Writes the DP-SGD gradient of a batch into ``p.grad``: clipped per frame, summed, noised, scaled.

    The parameters are read (detached, so their storage is shared) and never
    replaced: they stay the views of the flat message that the rule steps.

    Args:
        model: The silo's model (checked by :func:`check_model`).
        noise_multiplier: sigma.
        max_grad_norm: C.
        expected_batch_size: q N, the divisor of the noised sum.
        seed: Seeds the noise.
    """

    def __init__(self, model: nn.Module, *, noise_multiplier: float, max_grad_norm: float,
                 expected_batch_size: float, seed: int) -> None:
        check_model(model)
        self.model = model
        self.noise_multiplier = noise_multiplier
        self.max_grad_norm = max_grad_norm
        self.expected_batch_size = expected_batch_size
        self.named = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
        self.generator = torch.Generator().manual_seed(seed + NOISE_SEED_OFFSET)
        self._per_sample = self._make_per_sample()

    def _make_per_sample(self) -> Callable:
        def one(params: dict, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            return _squared_error(functional_call(self.model, params, (x.unsqueeze(0),)), y)

        # randomness="different": each frame its own dropout mask, drawn from the global generator (the trainer's)
        return vmap(grad_and_value(one), in_dims=(None, 0, 0), randomness="different")

    def per_sample(self, x: torch.Tensor, y: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Each frame's gradient (one ``(B, *p.shape)`` tensor per parameter) and loss ``(B,)``."""
        params = {name: p.detach() for name, p in self.named}
        grads, losses = self._per_sample(params, x, y)
        return [grads[name] for name, _ in self.named], losses

    def clipped_sum(self, grads: list[torch.Tensor]) -> list[torch.Tensor]:
        """The sum over frames of each frame's gradient clipped to norm C over all parameters jointly."""
        num = grads[0].shape[0]
        norms = torch.stack([g.reshape(num, -1).pow(2).sum(1) for g in grads]).sum(0).sqrt()
        factor = (self.max_grad_norm / (norms + CLIP_EPS)).clamp(max=1.0)
        return [torch.einsum("i,i...->...", factor, g) for g in grads]

    @torch.no_grad()
    def _noise_(self, total: torch.Tensor) -> torch.Tensor:
        std = self.noise_multiplier * self.max_grad_norm
        if std > 0:
            total.add_(torch.normal(0.0, std, total.shape, generator=self.generator))
        return total.div_(self.expected_batch_size)

    def backward(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Set ``p.grad`` of every trainable parameter to the noised gradient of batch ``(x, y)``.

        Returns:
            The batch's summed loss over the expected batch size: the estimate of
            the mean loss that the gradient follows, 0 for an empty batch.
        """
        if len(x):
            grads, losses = self.per_sample(x, y)
            totals = self.clipped_sum(grads)
            loss = float(losses.sum()) / self.expected_batch_size
        else:  # an empty Poisson batch: nothing to differentiate, the noise alone is the step
            totals = [torch.zeros_like(p) for _, p in self.named]
            loss = 0.0
        for (_, p), total in zip(self.named, totals):
            p.grad = self._noise_(total)
        return loss

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


class PrivacyAccountant:
    """Epsilon spent so far at a fixed delta: opacus' RDP accountant for the subsampled Gaussian.

    Args:
        delta: The delta epsilon is given at.
    """

    def __init__(self, delta: float) -> None:
        rdp_accountant, _ = _opacus_parts()
        self.delta = delta
        self.accountant = rdp_accountant()

    def step(self, *, noise_multiplier: float, sample_rate: float) -> None:
        """Count one step of the subsampled Gaussian mechanism."""
        self.accountant.step(noise_multiplier=noise_multiplier, sample_rate=sample_rate)

    def epsilon(self) -> float:
        """Epsilon at :attr:`delta` after the steps counted (0 before any; inf for sigma 0)."""
        return float(self.accountant.get_epsilon(delta=self.delta))

    def state_dict(self) -> dict:
        # plain lists, which torch.load(weights_only=True) reads back (opacus keeps tuples in an OrderedDict)
        return {"history": [[float(s), float(q), int(n)] for s, q, n in self.accountant.history]}

    def load_state_dict(self, state: dict) -> None:
        self.accountant.history = [(float(s), float(q), int(n)) for s, q, n in state["history"]]


class DpSgd:
    """Everything a :class:`dfl.dpasgd.LocalTrainer` needs for DP-SGD: sampler, gradient, accountant.

    Args:
        model: The silo's model.
        num_frames: Frames of the silo.
        batch_size: Expected batch size (``train.batch_size``).
        seed: The trainer's seed (sampling and noise derive theirs from it).
        noise_multiplier: sigma (``train.dp.noise_multiplier``).
        max_grad_norm: C (``train.dp.max_grad_norm``).
        delta: ``train.dp.delta``.
    """

    def __init__(self, model: nn.Module, num_frames: int, *, batch_size: int, seed: int, noise_multiplier: float,
                 max_grad_norm: float, delta: float) -> None:
        self.sampler = PoissonSampler(num_frames, batch_size, seed)
        self.gradient = PrivateGradient(model, noise_multiplier=noise_multiplier, max_grad_norm=max_grad_norm,
                                        expected_batch_size=self.sampler.batch_size, seed=seed)
        self.accountant = PrivacyAccountant(delta)
        self.noise_multiplier = noise_multiplier

    @classmethod
    def from_config(cls, model: nn.Module, num_frames: int, dp, *, batch_size: int, seed: int) -> DpSgd:
        """Built from ``dp``, a :class:`dfl.config.DpConfig`."""
        return cls(model, num_frames, batch_size=batch_size, seed=seed, noise_multiplier=dp.noise_multiplier,
                   max_grad_norm=dp.max_grad_norm, delta=dp.delta)

    @property
    def delta(self) -> float:
        return self.accountant.delta

    def backward(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Noised gradient of the batch into ``p.grad``, and the step counted; returns the loss estimate."""
        loss = self.gradient.backward(x, y)
        self.accountant.step(noise_multiplier=self.noise_multiplier, sample_rate=self.sampler.sample_rate)
        return loss

    def epsilon(self) -> float:
        return self.accountant.epsilon()

    def state_dict(self) -> dict:
        """The noise generator and the accountant (the sampler is the trainer's ``sampler`` entry)."""
        return {"noise": self.gradient.state_dict(), "accountant": self.accountant.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.gradient.load_state_dict(state["noise"])
        self.accountant.load_state_dict(state["accountant"])
