"""Normalisation variants, local rules (Adam, SGD, QGM, gradient tracking), schedule, augmentation,
evaluation protocols and test-time adaptation."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

from dfl import config, mixing, overlay, topology
from dfl.data import augment, load_frames
from dfl.delay import DelayParams
from dfl.errors import DflError
from dfl.flat import flatten_into, local_parameters
from dfl.models import build, count_parameters, load_model, save_model
from dfl.optim import Schedule, make_rule
from dfl.protocols import domain_indices, evaluate_local, from_sums, residual_sums, sequence_names
from dfl.simulate import mix_

from conftest import REPO, SQUARE

HMB = REPO / "tests" / "data" / "udacity_hmb3" / "HMB_3_sample"


@pytest.mark.parametrize("name", ["dronet", "fadnet"])
def test_norm_variants_have_the_same_parameters_and_local_ones_stay_home(name):
    shape = (1, 64, 64)
    counts = {norm: count_parameters(build(name, shape, norm)) for norm in ("batch", "group", "local")}
    assert len(set(counts.values())) == 1
    group = build(name, shape, "group")
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in group.modules())
    assert not list(group.buffers())  # GroupNorm keeps no running statistics
    local = build(name, shape, "local")
    bn_affine = sum(p.numel() for m in local.modules() if isinstance(m, nn.BatchNorm2d) for p in m.parameters())
    msg = flatten_into(local)
    assert msg.num_params == counts["local"] - bn_affine
    assert sum(p.numel() for p in local_parameters(local)) == bn_affine
    assert flatten_into(build(name, shape, "batch")).num_params == counts["batch"]


def test_norm_survives_a_checkpoint(tmp_path):
    model = build("fadnet", (1, 32, 32), "group")
    save_model(tmp_path / "m.pt", model, name="fadnet", input_shape=(1, 32, 32))
    again, meta = load_model(tmp_path / "m.pt")
    assert meta["norm"] == "group" and isinstance(again.input_norm, nn.GroupNorm)


def test_schedule_warms_up_then_decays_to_the_floor():
    s = Schedule(0.1, total_steps=100, warmup=0.1, decay="cosine", final=0.01)
    assert s.at(0) == pytest.approx(0.01) and s.at(9) == pytest.approx(0.1)
    assert s.at(10) == pytest.approx(0.1)
    assert s.at(99) == pytest.approx(0.001)
    values = [s.at(k) for k in range(10, 100)]
    assert all(a >= b for a, b in zip(values, values[1:]))
    assert Schedule(0.5).at(1234) == 0.5


class Point(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.x = nn.Parameter(torch.zeros(dim))


def quadratic_run(algorithm: str, rounds: int = 400, lr: float = 0.1) -> np.ndarray:
    """Four silos on a ring, silo i minimising ||x - c_i||^2 / 2; returns their final points."""
    g = overlay.build("ring", topology.load(SQUARE), DelayParams(model_bits=1e3))
    a = mixing.consensus_matrix(g)
    views = [mixing.OverlayView.for_rank(g, a, r) for r in range(4)]
    centres = torch.tensor([[4.0, 0.0], [0.0, -2.0], [-3.0, 1.0], [1.0, 5.0]])
    models = [Point(2) for _ in range(4)]
    msgs = [flatten_into(m, copies=2 if algorithm == "gt" else 1) for m in models]
    rules = [make_rule(algorithm, m, msg, momentum=0.0) for m, msg in zip(models, msgs)]
    for _ in range(rounds):
        for m, rule, c in zip(models, rules, centres):
            rule.begin_round()
            m.x.grad = (m.x.detach() - c).clone()
            rule.step_(lr)
        mix_(views, msgs)
        for rule in rules:
            rule.end_round()
    return np.stack([m.x.detach().numpy() for m in models]), centres.mean(0).numpy()


def test_gradient_tracking_removes_the_heterogeneity_bias_of_plain_sgd():
    sgd, optimum = quadratic_run("sgd")
    gt, _ = quadratic_run("gt")
    # a constant step leaves decentralised SGD's silos at biased points; tracking reaches the optimum
    assert np.abs(sgd - optimum).max() > 0.3
    assert np.abs(gt - optimum).max() < 1e-4


def test_quasi_global_momentum_buffer_follows_the_mixed_model():
    model = Point(3)
    msg = flatten_into(model)
    rule = make_rule("qgm", model, msg, momentum=0.5)
    rule.begin_round()
    model.x.grad = torch.ones(3)
    rule.step_(0.1)  # x = -0.1
    msg.params.copy_(torch.tensor([-0.3, 0.0, 0.1]))  # what mixing made of it
    rule.end_round()
    # m = 0.5 * 0 + 0.5 * (x_start - x_mixed) / lr
    assert torch.allclose(rule.buf, 0.5 * torch.tensor([3.0, 0.0, -1.0]))
    rule.begin_round()
    model.x.grad = torch.zeros(3)
    rule.step_(0.1)  # heavy ball on the buffer alone
    assert torch.allclose(msg.params, torch.tensor([-0.3, 0.0, 0.1]) - 0.1 * 0.5 * rule.buf)


def test_adam_reset_clears_the_moments():
    model = Point(2)
    rule = make_rule("adam", model, flatten_into(model), reset_state=True)
    model.x.grad = torch.ones(2)
    rule.step_(0.1)
    assert rule.optimizer.state
    rule.end_round()
    assert not rule.optimizer.state


def test_augment_shift_moves_pixels_and_corrects_the_angle():
    images = torch.zeros(64, 1, 4, 20)
    images[:, :, :, 10] = 1.0  # one bright column
    angles = torch.zeros(64)
    out, out_angles = augment(images, angles, torch.Generator().manual_seed(0), shift=0.2, shift_angle=0.8)
    cols = out[:, 0, 0, :].argmax(dim=1) - 10  # where the column went
    assert cols.abs().max() <= 4 and len(set(cols.tolist())) > 3
    assert torch.allclose(out_angles, cols.float() * 0.8 / 20)
    assert torch.equal(images[:, :, :, 10], torch.ones(64, 1, 4))  # input untouched
    dim, _ = augment(torch.full((8, 1, 4, 4), 0.5), torch.zeros(8), torch.Generator().manual_seed(1), contrast=0.5)
    assert torch.allclose(dim, torch.full_like(dim, 0.5))  # a flat frame has no contrast to change


def test_pooled_residual_sums_equal_direct_metrics():
    rng = np.random.default_rng(0)
    y, p = rng.normal(size=50), rng.normal(size=50)
    rmse, eva = from_sums(residual_sums(y[:20], p[:20]) + residual_sums(y[20:], p[20:]))
    assert rmse == pytest.approx(math.sqrt(np.mean((y - p) ** 2)))
    assert eva == pytest.approx(1 - np.var(y - p) / np.var(y))


def test_synthetic_test_frames_know_their_silo(synth4):
    cfg = config.from_dict({"data": {"format": "synth", "root": str(synth4), "input_size": 32},
                            "topology": {"name": str(SQUARE)}})
    train = load_frames(synth4 / "training", fmt="dronet", size=(32, 32))
    test = load_frames(synth4 / "testing", fmt="dronet", size=(32, 32))
    parts = [train.subset(np.flatnonzero(train.groups == g)) for g in range(4)]
    domains = domain_indices(cfg, test, [sequence_names(p) for p in parts])
    assert sum(len(d) for d in domains) == len(test)  # every test frame belongs to exactly one silo
    listed = (synth4 / "testing" / "test" / "domains.txt").read_text().split()
    for rank, idx in enumerate(domains):
        assert {listed[i] for i in idx} <= {f"silo_{rank:02d}"}
    off = config.from_dict({**config.to_dict(cfg), "eval": {"domains": "none"}})
    assert domain_indices(off, test, [sequence_names(p) for p in parts]) is None
    mapped = config.from_dict({**config.to_dict(cfg), "eval": {"domains": {"test": "silo_02"}}})
    assert [len(d) for d in domain_indices(mapped, test, [sequence_names(p) for p in parts])] == [0, 0, len(test), 0]
    bad = config.from_dict({**config.to_dict(cfg), "eval": {"domains": {"blk_99": "silo_02"}}})
    with pytest.raises(DflError, match="blk_99"):
        domain_indices(bad, test, [sequence_names(p) for p in parts])


def test_protocols_in_one_process(synth4):
    cfg = config.from_dict({"data": {"format": "synth", "root": str(synth4), "input_size": 32},
                            "model": {"name": "dronet", "norm": "local"}, "topology": {"name": str(SQUARE)}})
    train = load_frames(synth4 / "training", fmt="dronet", size=(32, 32))
    test = load_frames(synth4 / "testing", fmt="dronet", size=(32, 32))
    parts = [train.subset(np.flatnonzero(train.groups == g)) for g in range(4)]
    models = []
    for seed in range(4):
        torch.manual_seed(seed)
        models.append(build("dronet", (1, 32, 32), "local"))
    scores, averaged = evaluate_local(models, parts, test, domain_indices(cfg, test, [sequence_names(p) for p in parts]), cfg)
    assert {"rmse", "eva", "per_silo_rmse", "per_silo_eva", "local_rmse", "consensus"} <= set(scores)
    assert scores["consensus"] > 0
    # the global model holds the mean of the silos' parameters, local ones included
    want = torch.stack([models[i].backbone.stem.weight.detach() for i in range(4)]).mean(0)
    assert torch.allclose(averaged.backbone.stem.weight, want, atol=1e-6)
    want_bn = torch.stack([models[i].backbone.block1.bn1.weight.detach() for i in range(4)]).mean(0)
    assert torch.allclose(averaged.backbone.block1.bn1.weight, want_bn, atol=1e-6)


def test_config_keys_of_the_learning_methods():
    cfg = config.from_dict({}, ["train.algorithm=gt", "train.augment.flip=true", "model.norm=local",
                                "train.decay=cosine", "train.warmup=0.05"])
    assert cfg.train.algorithm == "gt" and cfg.train.augment.flip and cfg.model.norm == "local"
    for override, key in (("train.algorithm=lamb", "train.algorithm"), ("model.norm=layer", "model.norm"),
                          ("train.augment.shift=1.5", "train.augment.shift"), ("train.augment.tilt=1", "train.augment.tilt"),
                          ("train.momentum=1.0", "train.momentum"), ("eval.domains=all", "eval.domains")):
        with pytest.raises(DflError, match=key.replace(".", r"\.")):
            config.from_dict({}, [override])


def test_adabn_adapts_statistics_to_new_frames(tmp_path):
    model = build("fadnet", (1, 32, 32))
    save_model(tmp_path / "m.pt", model, name="fadnet", input_shape=(1, 32, 32))
    proc = subprocess.run([sys.executable, "-m", "dfl.adapt", "--checkpoint", str(tmp_path / "m.pt"),
                           "--images", str(HMB / "images"), "--out", str(tmp_path / "a.pt")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    adapted, meta = load_model(tmp_path / "a.pt")
    frames = load_frames(HMB.parent, fmt="dronet", size=(32, 32))
    pixel_mean = float(frames.images.astype(np.float64).mean() / 255.0)
    assert float(adapted.input_norm.running_mean[0]) == pytest.approx(pixel_mean, abs=1e-3)
    assert meta["adapted_frames"] == len(frames)
    save_model(tmp_path / "g.pt", build("fadnet", (1, 32, 32), "group"), name="fadnet", input_shape=(1, 32, 32))
    refused = subprocess.run([sys.executable, "-m", "dfl.adapt", "--checkpoint", str(tmp_path / "g.pt"),
                              "--images", str(HMB / "images"), "--out", str(tmp_path / "b.pt")],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "no BatchNorm" in refused.stderr and not (tmp_path / "b.pt").exists()


def test_gradient_tracking_doubles_the_message_and_the_delay_model_counts_it(synth4):
    from dfl.flat import message_numel
    from dfl.simulate import Federation

    frames = load_frames(synth4 / "training", fmt="dronet", size=(32, 32))
    parts = [frames.subset(np.flatnonzero(frames.groups == g)) for g in range(4)]

    def federation(algorithm: str) -> Federation:
        return Federation(config.from_dict({"topology": {"name": str(SQUARE)}, "model": {"name": "dronet"},
                                            "data": {"input_size": 32}, "train": {"algorithm": algorithm}}), parts)

    adam, gt = federation("adam"), federation("gt")
    n = adam.messages[0].num_params
    assert adam.messages[0].nbytes == message_numel(n) * 4
    assert gt.messages[0].nbytes == message_numel(n, 2) * 4
    assert gt.delay_params.model_bits == pytest.approx(2 * adam.delay_params.model_bits, rel=1e-4)
    assert overlay.cycle_time(gt.overlay).ms > overlay.cycle_time(adam.overlay).ms
