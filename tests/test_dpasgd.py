"""DPASGD over real gloo processes equals a one-process simulation of X <- A X."""

from pathlib import Path

import numpy as np
import pytest
import torch

from dfl import delay, mixing, overlay, topology
from dfl.comm import Mixer
from dfl.data import Frames
from dfl.dpasgd import LocalTrainer, MinibatchSampler, run
from dfl.optim import Schedule
from dfl.simulate import mix_
from dfl.flat import FlatMessage, flatten_into
from dfl.links import LinkLayer
from dfl.models import build

from procs import spawn

SQUARE = Path(__file__).parent / "data" / "square.gml"
SHAPE = (1, 16, 16)
ROUNDS = 20
SEED = 3


def fake_frames(rank: int, n: int = 40) -> Frames:
    rng = np.random.default_rng(100 + rank)
    images = rng.integers(0, 256, size=(n, *SHAPE), dtype=np.uint8)
    angles = (images.reshape(n, -1).mean(axis=1) / 255.0 - 0.5).astype(np.float32) + 0.1 * rank
    return Frames(images, angles.astype(np.float32), np.zeros(n, dtype=np.int64), ("g",), "fake")


def build_overlay(design: str):
    topo = topology.load(SQUARE)
    params = delay.DelayParams(model_bits=1e6, compute_ms=1.0)
    g = overlay.build(design, topo, params)
    return g, mixing.consensus_matrix(g)


#: (design, local steps, algorithm, norm, augmentation) of each parity case; ``adam_reset`` is Adam with its moments
#: cleared after every exchange (``train.optimizer_state: reset``).
CASES = [("ring", 1, "adam", "batch", False), ("mst", 2, "adam", "batch", False),
         ("complete", 2, "adam_reset", "group", True),
         ("ring", 2, "qgm", "local", True), ("mst", 1, "gt", "batch", False), ("ring", 1, "sgd", "group", True)]
LR = {"adam": 1e-3, "adam_reset": 1e-3, "sgd": 1e-3, "qgm": 1e-3, "gt": 1e-3}


def make_trainer(rank: int, algorithm: str = "adam", norm: str = "batch", aug: bool = False):
    torch.manual_seed(SEED)
    model = build("dronet", SHAPE, norm)
    msg = flatten_into(model, copies=2 if algorithm == "gt" else 1)
    augment = {"flip": True, "shift": 0.1, "shift_angle": 0.5, "brightness": 0.2} if aug else None
    trainer = LocalTrainer(model, fake_frames(rank), batch_size=8, lr=Schedule(LR[algorithm], 40, 0.1, "cosine"),
                           seed=SEED * 1000 + rank, algorithm=algorithm.removesuffix("_reset"), message=msg,
                           augment=augment, reset_state=algorithm.endswith("_reset"))
    return trainer, msg


def silo_worker(rank, world, design, local_steps, algorithm, norm, aug, out_dir):
    g, a = build_overlay(design)
    view = mixing.OverlayView.for_rank(g, a, rank)
    trainer, msg = make_trainer(rank, algorithm, norm, aug)
    links = LinkLayer(view, emulate=False, compute_ms=1.0)
    mixer = Mixer(view, msg, links, timeout_s=30)
    run(trainer, mixer, links, local_steps=local_steps, start_round=0, rounds=ROUNDS, after_round=lambda r: None)
    torch.save(msg.payload.clone(), Path(out_dir) / f"params_{rank}.pt")


def simulate(design: str, local_steps: int, algorithm: str = "adam", norm: str = "batch",
             aug: bool = False, mix: bool = True) -> np.ndarray:
    """The one-process simulation (``dfl.simulate.mix_``) of the same silos (``mix=False``: no exchange at all)."""
    torch.set_num_threads(1)  # as in every silo: a different kernel split rounds differently
    g, a = build_overlay(design)
    views = [mixing.OverlayView.for_rank(g, a, r) for r in range(4)]
    silos = [make_trainer(r, algorithm, norm, aug) for r in range(4)]
    for _ in range(ROUNDS):
        for trainer, _msg in silos:
            trainer.begin_round()
            for _ in range(local_steps):
                trainer.step()
        before = torch.stack([msg.payload.clone() for _, msg in silos])
        if mix:
            mix_(views, [msg for _, msg in silos])
            after = torch.stack([msg.payload for _, msg in silos])
            assert torch.allclose(after.double(), torch.from_numpy(a) @ before.double(), atol=1e-5)  # it is X <- A X
        for trainer, _msg in silos:
            trainer.end_round()
    return torch.stack([msg.payload for _, msg in silos]).numpy()


@pytest.mark.parametrize("design, local_steps, algorithm, norm, aug", CASES)
def test_processes_equal_one_process_simulation(tmp_path, design, local_steps, algorithm, norm, aug):
    spawn(silo_worker, 4, design, local_steps, algorithm, norm, aug, str(tmp_path))
    got = np.stack([torch.load(tmp_path / f"params_{r}.pt").numpy() for r in range(4)])
    want = simulate(design, local_steps, algorithm, norm, aug)
    assert np.abs(got - want).max() < 1e-5
    # training did something, and mixing pulled the silos together: they moved from the initial
    # model, and they are far closer to each other than the same silos trained without exchange
    init = make_trainer(0, algorithm, norm)[1].params.numpy()
    n = init.size
    assert np.abs(want[:, :n] - init).max() > 1e-3
    alone = simulate(design, local_steps, algorithm, norm, aug, mix=False)[:, :n]
    spread = np.linalg.norm(want[:, :n] - want[:, :n].mean(axis=0), axis=1).mean()
    spread_alone = np.linalg.norm(alone - alone.mean(axis=0), axis=1).mean()
    assert spread < 0.5 * spread_alone, (spread, spread_alone)


def test_flat_message_params_are_views():
    torch.manual_seed(0)
    model = build("dronet", SHAPE)
    before = [p.detach().clone() for p in model.parameters()]
    msg = flatten_into(model)
    assert all(torch.equal(b, p) for b, p in zip(before, model.parameters()))
    msg.params.zero_()
    assert all(float(p.abs().sum()) == 0 for p in model.parameters())
    msg.seal(round=7, sender=2, virtual_s=1.25, wall_s=3.5)
    head = msg.read_header()
    assert head["round"] == 7 and head["sender"] == 2 and head["virtual_s"] == 1.25
    assert head["crc32"] == msg.checksum()
    assert FlatMessage(msg.num_params).buffer.numel() == msg.buffer.numel()


def test_sampler_covers_each_epoch_and_resumes():
    s = MinibatchSampler(10, 4, seed=1)
    first = torch.cat([s.next() for _ in range(2)])
    assert len(set(first.tolist())) == 8
    state = s.state_dict()
    a = [s.next().tolist() for _ in range(5)]
    s.load_state_dict(state)
    assert a == [s.next().tolist() for _ in range(5)]


def poisoned_worker(rank, world, out_dir):
    g, a = build_overlay("complete")
    view = mixing.OverlayView.for_rank(g, a, rank)
    trainer, msg = make_trainer(rank)
    links = LinkLayer(view, emulate=False, compute_ms=1.0)
    mixer = Mixer(view, msg, links, timeout_s=20, max_bad_messages=3)
    log = []
    try:
        for r in range(6):
            trainer.step()
            if rank == 3:
                msg.params[0] = float("nan")  # a peer that sends garbage
            before = msg.params.clone()
            stats = mixer.mix_(r, last=r == 5)
            log.append({"round": r, "rejected": stats.rejected, "finite": bool(torch.isfinite(msg.params).all()),
                        "before": before, "after": msg.params.clone()})
    except Exception as exc:  # noqa: BLE001 - the test inspects what was raised
        log.append({"error": f"{type(exc).__name__}: {exc}"})
    torch.save(log, Path(out_dir) / f"log_{rank}.pt")


def test_poisoned_messages_are_refused_then_abort(tmp_path):
    spawn(poisoned_worker, 4, str(tmp_path))
    for rank in range(3):
        log = torch.load(tmp_path / f"log_{rank}.pt", weights_only=False)
        rounds = [x for x in log if "round" in x]
        assert [x["rejected"] for x in rounds] == [1, 1]  # the third bad message aborts
        assert all(x["finite"] for x in rounds)
        assert "PeerFailure" in log[-1]["error"] and "3 bad messages in a row from silo 3 (D)" in log[-1]["error"]
        assert "non-finite" in log[-1]["error"]
        # silo 3's weight stayed with the receiver: the result is the mean of the healthy three
        # (complete overlay, A = 1/4), computed from their own parameters only
    healthy = [torch.load(tmp_path / f"log_{r}.pt", weights_only=False)[0] for r in range(3)]
    mean_healthy = sum(0.25 * h["before"] for h in healthy)
    for rank, h in enumerate(healthy):
        assert torch.allclose(h["after"], mean_healthy + 0.25 * h["before"], atol=1e-6)
