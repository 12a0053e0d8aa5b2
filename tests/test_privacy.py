"""Differential privacy (``train.dp``, :mod:`dfl.privacy`): clipping, noise, accounting, Poisson batches, resume."""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest
import torch

from dfl import config
from dfl.config import DpConfig
from dfl.data import Frames, to_float
from dfl.dpasgd import LocalTrainer
from dfl.errors import DflError
from dfl.flat import flatten_into
from dfl.models import build
from dfl.privacy import PoissonSampler

SHAPE = (1, 32, 32)


def fake_frames(n: int, seed: int = 0) -> Frames:
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(n, *SHAPE), dtype=np.uint8)
    angles = (images.reshape(n, -1).mean(axis=1) / 255.0 - 0.5 + 0.3 * rng.normal(size=n)).astype(np.float32)
    return Frames(images, angles, np.zeros(n, dtype=np.int64), ("g",), "fake")


def dp_trainer(n: int = 40, *, batch_size: int = 8, sigma: float = 1.0, clip: float = 1.0, delta: float = 1e-5,
               name: str = "dronet", norm: str = "group", algorithm: str = "sgd", augment: dict | None = None,
               dropout: bool = True, seed: int = 5, frames_seed: int = 0):
    torch.manual_seed(0)
    model = build(name, SHAPE, norm)
    if not dropout:
        model.dropout.p = 0.0  # per-sample references below cannot replay the trainer's dropout masks
    msg = flatten_into(model, copies=2 if algorithm == "gt" else 1)
    dp = DpConfig(enabled=True, noise_multiplier=sigma, max_grad_norm=clip, delta=delta)
    trainer = LocalTrainer(model, fake_frames(n, frames_seed), batch_size=batch_size, lr=1e-3, seed=seed,
                           algorithm=algorithm, message=msg, augment=augment, dp=dp)
    return trainer, model, msg


def flat_grad(model) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in model.parameters()])


def per_sample_loop(model, trainer, idx: torch.Tensor) -> torch.Tensor:
    """Each frame's gradient of its squared error, one backward pass per frame (rows of the result)."""
    rows = []
    for i in idx.tolist():
        x = to_float(trainer.images[i : i + 1])
        loss = ((model(x).reshape(()) - trainer.angles[i]) ** 2)
        rows.append(torch.cat([g.reshape(-1) for g in torch.autograd.grad(loss, list(model.parameters()))]))
    return torch.stack(rows)


def clipped(grads: torch.Tensor, clip: float) -> torch.Tensor:
    norms = grads.norm(dim=1, keepdim=True)  # over all parameters at once
    return grads * (clip / (norms + 1e-6)).clamp(max=1.0)


@pytest.mark.parametrize("name", ["dronet", "fadnet"])
@pytest.mark.parametrize("clip", ["tiny", "median"])
def test_step_gradient_is_the_mean_of_per_sample_clipped_gradients(name, clip):
    # batch_size = N: q = 1, every frame in the batch, and the expected batch size is N
    trainer, model, _ = dp_trainer(6, batch_size=6, sigma=0.0, name=name, dropout=False)
    model.train()
    grads = per_sample_loop(model, trainer, torch.arange(6))
    norms = grads.norm(dim=1)
    c = 1e-4 if clip == "tiny" else float(norms.median())
    trainer.dp.gradient.max_grad_norm = c
    if clip == "median":
        assert (norms > c * 1.01).any() and (norms < c * 0.99).any()  # both branches of the clip
    else:
        assert (norms > 100 * c).all()
    want = clipped(grads, c).mean(0)
    trainer.step()
    got = flat_grad(model)
    assert torch.allclose(got, want, rtol=1e-4, atol=1e-5 * float(want.abs().max()))
    assert not torch.allclose(got, grads.mean(0), rtol=1e-2)  # clipping did something
    assert float(got.norm()) <= c * (1 + 1e-5)


def test_a_poisson_batch_is_summed_and_divided_by_the_expected_batch_size():
    trainer, model, _ = dp_trainer(20, batch_size=5, sigma=0.0, clip=0.05, dropout=False)
    model.train()
    twin = PoissonSampler(20, 5, seed=0)
    twin.load_state_dict(trainer.sampler.state_dict())
    idx = twin.next()
    assert 0 < len(idx) != 5  # a batch whose size is not the expected one tells the divisors apart
    want = clipped(per_sample_loop(model, trainer, idx), 0.05).sum(0) / 5
    loss = trainer.step()
    assert torch.allclose(flat_grad(model), want, rtol=1e-4, atol=1e-5 * float(want.abs().max()))
    x = to_float(trainer.images[idx])
    with torch.no_grad():
        losses = (model(x).squeeze(1) - trainer.angles[idx]) ** 2  # parameters moved: compare loosely
    assert loss == pytest.approx(float(losses.sum()) / 5, rel=0.05)


def test_noise_has_std_sigma_c_over_the_expected_batch_size(monkeypatch):
    sigma, clip, batch = 0.7, 0.5, 8
    trainer, model, _ = dp_trainer(40, batch_size=batch, sigma=sigma, clip=clip)
    want = sigma * clip / batch
    monkeypatch.setattr(trainer.sampler, "next", lambda: torch.zeros(0, dtype=torch.long))
    assert trainer.step() == 0.0  # an empty batch: noise only
    first = flat_grad(model).double()
    assert float(first.std()) == pytest.approx(want, rel=0.01)
    assert abs(float(first.mean())) < 5 * want / first.numel() ** 0.5
    trainer.step()
    second = flat_grad(model).double()
    assert abs(float(torch.corrcoef(torch.stack([first, second]))[0, 1])) < 0.01  # fresh noise every step

    # a full batch: the noisy gradient minus the same step without noise is the noise again
    noisy, noisy_model, _ = dp_trainer(40, batch_size=batch, sigma=sigma, clip=clip)
    clean, clean_model, _ = dp_trainer(40, batch_size=batch, sigma=0.0, clip=clip)
    noisy.step()
    clean.step()
    diff = (flat_grad(noisy_model) - flat_grad(clean_model)).double()
    assert float(flat_grad(clean_model).abs().max()) > 0
    assert float(diff.std()) == pytest.approx(want, rel=0.01)


def accountant_epsilon(sigma: float, q: float, steps: int, delta: float) -> float:
    """opacus' RDP analysis, called directly."""
    from opacus.accountants import RDPAccountant
    from opacus.accountants.analysis.rdp import compute_rdp, get_privacy_spent

    orders = RDPAccountant.DEFAULT_ALPHAS
    rdp = compute_rdp(q=q, noise_multiplier=sigma, steps=steps, orders=orders)
    return float(get_privacy_spent(orders=orders, rdp=rdp, delta=delta)[0])


def test_epsilon_is_opacus_rdp_accountant_and_moves_the_right_way():
    trainer, _, _ = dp_trainer(50, batch_size=10, sigma=1.1, delta=1e-5)
    assert trainer.privacy_spent() == 0.0
    for _ in range(4):
        trainer.step()
    eps4 = trainer.privacy_spent()
    assert eps4 == pytest.approx(accountant_epsilon(1.1, 0.2, 4, 1e-5), rel=1e-9)
    for _ in range(4):
        trainer.step()
    eps8 = trainer.privacy_spent()
    assert eps8 == pytest.approx(accountant_epsilon(1.1, 0.2, 8, 1e-5), rel=1e-9)
    assert eps8 > eps4 > 0
    louder, _, _ = dp_trainer(50, batch_size=10, sigma=2.0, delta=1e-5)
    for _ in range(8):
        louder.step()
    assert 0 < louder.privacy_spent() < eps8
    assert louder.privacy_spent() == pytest.approx(accountant_epsilon(2.0, 0.2, 8, 1e-5), rel=1e-9)
    # the same steps at a smaller delta cost more epsilon
    assert trainer.dp.accountant.accountant.get_epsilon(delta=1e-7) > eps8


def test_no_dp_no_epsilon_and_from_config_reads_train_dp():
    frames = fake_frames(12)
    on = config.from_dict({"model": {"name": "dronet"},
                           "train": {"dp": {"enabled": True, "noise_multiplier": 0.5, "max_grad_norm": 2.0}}})
    off = config.from_dict({"model": {"name": "dronet"}})
    trainers = {}
    for label, cfg in (("on", on), ("off", off)):
        model = build("dronet", SHAPE, cfg.model.norm)
        trainers[label] = LocalTrainer.from_config(model, frames, cfg.train, seed=1, total_steps=10,
                                                   message=flatten_into(model))
    assert trainers["off"].dp is None and trainers["off"].privacy_spent() is None
    dp = trainers["on"].dp
    assert dp.noise_multiplier == 0.5 and dp.gradient.max_grad_norm == 2.0 and dp.delta == 1e-5
    assert isinstance(trainers["on"].sampler, PoissonSampler)
    assert dp.sampler.sample_rate == 1.0  # batch_size 32 > 12 frames: every frame, every step


def test_poisson_batches_average_q_n():
    n, batch, draws = 200, 20, 2000
    s = PoissonSampler(n, batch, seed=3)
    q = batch / n
    batches = [s.next() for _ in range(draws)]
    sizes = np.array([len(b) for b in batches])
    assert sizes.mean() == pytest.approx(q * n, abs=0.5)
    assert sizes.var() == pytest.approx(n * q * (1 - q), rel=0.15)  # binomial, not a fixed size
    assert all(torch.equal(b, b.unique()) for b in batches)  # no frame twice, increasing
    counts = np.bincount(torch.cat(batches).numpy(), minlength=n) / draws
    assert np.abs(counts - q).max() < 0.04  # every frame at rate q, independently of the others
    state = s.state_dict()
    again = [s.next() for _ in range(3)]
    s.load_state_dict(state)
    assert all(torch.equal(a, s.next()) for a in again)
    assert torch.equal(PoissonSampler(7, 32, seed=0).next(), torch.arange(7))  # q = 1


@pytest.mark.parametrize("algorithm", ["adam", "qgm", "gt"])
def test_parameters_stay_views_of_the_message(algorithm):
    trainer, model, msg = dp_trainer(16, batch_size=4, algorithm=algorithm)
    before = [(id(p), p.data_ptr()) for p in model.parameters()]
    start = msg.params.clone()
    for _ in range(2):
        trainer.begin_round()
        trainer.step()
        trainer.end_round()
    assert [(id(p), p.data_ptr()) for p in model.parameters()] == before
    lo, hi = msg.params.data_ptr(), msg.params.data_ptr() + msg.params.numel() * 4
    assert all(lo <= p.data_ptr() < hi for p in model.parameters())
    assert torch.isfinite(msg.payload).all() and not torch.equal(msg.params, start)  # the message itself moved


def test_state_dict_round_trip_continues_bit_for_bit():
    augment = {"flip": True, "brightness": 0.2, "shift": 0.1, "shift_angle": 0.5}

    def make():
        return dp_trainer(30, batch_size=6, sigma=0.8, algorithm="adam", augment=augment)

    trainer, _, msg = make()
    for _ in range(3):
        trainer.step()
    buf = io.BytesIO()
    torch.save({"params": msg.payload.clone(), "trainer": trainer.state_dict()}, buf)
    buf.seek(0)
    saved = torch.load(buf, weights_only=True)  # as dfl.checkpoint reads it
    losses = [trainer.step() for _ in range(4)]
    want, eps = msg.payload.clone(), trainer.privacy_spent()

    resumed, _, msg2 = make()
    msg2.payload.copy_(saved["params"])
    resumed.load_state_dict(saved["trainer"])
    assert [resumed.step() for _ in range(4)] == losses
    assert torch.equal(msg2.payload, want) and resumed.privacy_spent() == eps

    # without the state the same parameters continue differently (the state is what made them agree)
    fresh, _, msg3 = make()
    msg3.payload.copy_(saved["params"])
    for _ in range(4):
        fresh.step()
    assert not torch.equal(msg3.payload, want)


def test_dp_state_and_plain_state_do_not_mix():
    trainer, _, _ = dp_trainer(10)
    model = build("dronet", SHAPE, "group")
    plain = LocalTrainer(model, fake_frames(10), batch_size=4, lr=1e-3, seed=1, message=flatten_into(model))
    with pytest.raises(DflError, match="train.dp.enabled"):
        plain.load_state_dict(trainer.state_dict())
    with pytest.raises(DflError, match="train.dp.enabled"):
        trainer.load_state_dict(plain.state_dict())


@pytest.mark.parametrize("norm", ["batch", "local"])
def test_dp_refuses_batchnorm(norm):
    with pytest.raises(DflError) as err:
        dp_trainer(10, norm=norm)
    message = str(err.value)
    assert "\n" not in message and "BatchNorm2d" in message and "model.norm group" in message
    with pytest.raises(DflError, match="model.norm group"):
        config.from_dict({"model": {"norm": norm}, "train": {"dp": {"enabled": True}}})


def test_missing_opacus_is_one_line_and_the_core_still_runs(monkeypatch):
    monkeypatch.setitem(sys.modules, "opacus", None)  # import opacus now raises ImportError
    with pytest.raises(DflError) as err:
        dp_trainer(10)
    message = str(err.value)
    assert "\n" not in message and "pip install 'dfl[privacy]'" in message and "pip install opacus" in message
    model = build("dronet", SHAPE, "group")
    plain = LocalTrainer(model, fake_frames(10), batch_size=4, lr=1e-3, seed=1, message=flatten_into(model))
    assert np.isfinite(plain.step()) and plain.privacy_spent() is None


@pytest.mark.slow
def test_federation_reports_each_silos_epsilon(synth4, tmp_path):
    """A real 4-silo DP-SGD federation: every silo's epsilon in its rows, all of them in metrics and the summary."""
    import json

    from conftest import REPO, SQUARE, errors, torchrun
    from dfl.runlog import read_jsonl

    run_dir = tmp_path / "run"
    sets = [f"topology.name={SQUARE}", f"data.root={synth4}", "data.input_size=32", "data.synth_frames=48",
            "data.synth_test_frames=32", "model.name=dronet", "train.rounds=4", "eval.every=2", "checkpoint.every=0",
            "links.mode=none", "train.dp.enabled=true", "train.dp.noise_multiplier=1.0", "train.dp.max_grad_norm=0.5",
            "output.tensorboard=true", f"output.dir={run_dir}"]
    proc = torchrun(4, "--config", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)])
    assert proc.returncode == 0, errors(proc)
    last = [read_jsonl(run_dir / "silos" / f"silo_{r:02d}.jsonl")[-1]["epsilon"] for r in range(4)]
    assert all(0 < e < float("inf") for e in last)
    evals = read_jsonl(run_dir / "metrics.jsonl")
    assert evals[-1]["epsilon"] == pytest.approx(last) and evals[-1]["delta"] == 1e-5
    assert evals[0]["epsilon_max"] < evals[-1]["epsilon_max"]  # spent grows with the steps
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["epsilon_max"] == pytest.approx(max(last))
    # output.tensorboard wired through the silos: an event file per silo and one for the federation
    for folder in ["federation", *[f"silo_{r:02d}" for r in range(4)]]:
        events = list((run_dir / "tensorboard" / folder).glob("events.out.tfevents.*"))
        assert events and events[0].stat().st_size > 0, folder
