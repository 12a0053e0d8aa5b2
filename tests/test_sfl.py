"""Server-based FL: parity with one-process FedAvg, and the star's round time on both clocks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dfl import delay, overlay, topology
from dfl.dpasgd import LocalTrainer
from dfl.flat import flatten_into, message_numel
from dfl.models import build, count_parameters
from dfl.runlog import read_jsonl

from conftest import REPO, SQUARE, errors, torchrun

pytestmark = pytest.mark.slow
ROUNDS = 6


def sfl_args(root, run_dir, *more):
    sets = [f"topology.name={SQUARE}", f"data.root={root}", "data.input_size=32", "data.synth_frames=48",
            "data.synth_test_frames=32", "model.name=dronet", f"train.rounds={ROUNDS}", "eval.every=3",
            f"output.dir={run_dir}", *more]
    return ["--config", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)]]


def fedavg_reference(root, rounds: int, run_dir) -> np.ndarray:
    """One process: every client starts from the global model, one step, uniform average.

    Built from the same resolved config as the SFL run, so its norm, schedule and
    augmentation are the run's."""
    from dfl import config
    from dfl.data import load_frames, partition

    cfg = config.load_config(run_dir / "config.yaml")
    torch.set_num_threads(1)
    train = load_frames(root / "training", fmt="dronet", size=(32, 32))
    parts = partition(train, 4, method="by_sequence", seed=0)
    torch.manual_seed(0)
    global_model = build("dronet", (1, 32, 32), cfg.model.norm)
    glob = flatten_into(global_model)
    clients = []
    for k in range(4):
        torch.manual_seed(0)
        model = build("dronet", (1, 32, 32), cfg.model.norm)
        msg = flatten_into(model)
        clients.append((LocalTrainer.from_config(model, train.subset(parts[k]), cfg.train, seed=k,
                                                 total_steps=rounds, federated=False), msg))
    for _ in range(rounds):
        for trainer, msg in clients:
            with torch.no_grad():
                msg.params.copy_(glob.params)
            trainer.step()
        with torch.no_grad():
            glob.params.zero_()
            for _, msg in clients:
                glob.params.add_(msg.params, alpha=0.25)
    return glob.params.numpy().copy()


def test_sfl_equals_one_process_fedavg_and_star_round_time(synth4, tmp_path):
    run_dir = tmp_path / "run"
    tc = 5.0
    # a slow core (0.1 Gbit/s) makes the star's round far longer than the real compute and exchange, so
    # the wall clock can only match it if the delays are really injected
    proc = torchrun(5, *sfl_args(synth4, run_dir, f"links.compute_ms={tc}", "links.core_gbps=0.1"), module="dfl.sfl")
    assert proc.returncode == 0, errors(proc)
    from dfl.models import load_model

    model, meta = load_model(run_dir / "model.pt")
    got = torch.cat([p.detach().reshape(-1) for p in model.parameters()]).numpy()
    assert meta["overlay"] == "star"

    # the emulated round time is the star's download + compute + upload
    params = delay.DelayParams(model_bits=message_numel(count_parameters(model)) * 32, compute_ms=tc, core_gbps=0.1)
    want_ms = overlay.star_round_ms(overlay.star(topology.load(SQUARE), params))
    assert want_ms > 150
    server = read_jsonl(run_dir / "server.jsonl")
    em = np.array([r["emulated_s"] for r in server])
    assert np.diff(em)[1:] * 1e3 == pytest.approx(np.full(ROUNDS - 2, want_ms), rel=0.01)
    # the wall clock: at least the star's round (the holding), and not much more (compute is small here)
    wall_ms = np.diff([r["wall_s"] for r in server])[1:] * 1e3
    assert (wall_ms >= 0.99 * want_ms).all() and np.median(wall_ms) < 1.5 * want_ms, (wall_ms, want_ms)
    assert len(read_jsonl(run_dir / "metrics.jsonl")) == 2

    # parity: the same run with links off equals FedAvg in one process
    run2 = tmp_path / "run2"
    proc = torchrun(5, *sfl_args(synth4, run2, "links.mode=none"), module="dfl.sfl")
    assert proc.returncode == 0, errors(proc)
    model2, _ = load_model(run2 / "model.pt")
    got2 = torch.cat([p.detach().reshape(-1) for p in model2.parameters()]).numpy()
    want = fedavg_reference(synth4, ROUNDS, run2)
    assert np.abs(got2 - want).max() < 1e-5
    assert np.abs(got - got2).max() < 1e-5  # emulated delays never change what is learned
