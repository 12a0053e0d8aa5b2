"""End-to-end runs of the real launcher: torchrun, gloo on loopback, files on disk."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import yaml

from dfl import delay, overlay, topology
from dfl.flat import message_numel
from dfl.models import build, count_parameters, load_model
from dfl.runlog import read_jsonl

from conftest import REPO, checkpointed_params, errors, torchrun

pytestmark = pytest.mark.slow


def gaia_args(root, run_dir, *more):
    return ["--config", str(REPO / "launch" / "demo.yaml"),
            "--set", f"data.root={root}", "--set", "data.input_size=32", "--set", f"output.dir={run_dir}",
            "--set", "model.name=dronet", "--set", "data.synth_frames=48", "--set", "data.synth_test_frames=64",
            *[x for kv in more for x in ("--set", kv)]]


ROUNDS, TC = 24, 5.0


def gaia_ring_args(root, run_dir):
    return gaia_args(root, run_dir, f"train.rounds={ROUNDS}", "eval.every=12", "checkpoint.every=12",
                     f"links.compute_ms={TC}")


@pytest.fixture(scope="module")
def gaia_run(synth11, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("gaia") / "run"
    proc = torchrun(11, *gaia_ring_args(synth11, run_dir))
    assert proc.returncode == 0, errors(proc)
    return run_dir


def final_params(run_dir):
    return checkpointed_params(run_dir, ROUNDS - 1, 11)


def test_gaia_ring_eleven_silos(gaia_run):
    """11 silos on gaia/ring: files written, losses finite, emulated round time = Karp cycle time."""
    run_dir, rounds, tc = gaia_run, ROUNDS, TC

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert cfg["train"]["rounds"] == rounds and cfg["links"]["compute_ms"] == tc

    glob = read_jsonl(run_dir / "metrics.jsonl")
    assert [r["round"] for r in glob] == [11, 23]
    assert all(math.isfinite(r["rmse"]) and r["rmse"] > 0 for r in glob)

    model, meta = load_model(run_dir / "model.pt")
    assert meta["round"] == rounds - 1 and meta["topology"] == "gaia"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rmse"] == pytest.approx(glob[-1]["rmse"])

    rows = {r: read_jsonl(run_dir / "silos" / f"silo_{r:02d}.jsonl") for r in range(11)}
    for r, silo_rows in rows.items():
        assert [x["round"] for x in silo_rows] == list(range(rounds))
        assert all(math.isfinite(x["loss"]) for x in silo_rows)
        assert all(x["bytes_sent"] == x["bytes_received"] > 0 for x in silo_rows)  # ring: one in, one out
    assert sorted(p.name for p in (run_dir / "checkpoints" / "silo_07").iterdir()) == \
        ["round_000011.pt", "round_000023.pt"]

    # The emulated clock follows the max-plus recursion, so after a warm-up its
    # rate is the overlay's cycle time. Average over one lap of the ring.
    num_params = count_parameters(build("dronet", (1, 32, 32)))
    params = delay.DelayParams(model_bits=message_numel(num_params) * 32, compute_ms=tc)
    want_ms = overlay.round_ms(overlay.build("ring", topology.load("gaia"), params))
    em = np.array([[x["emulated_s"] for x in rows[r]] for r in range(11)])
    got_ms = (em[:, rounds - 1] - em[:, rounds - 12]) / 11 * 1e3
    assert got_ms == pytest.approx(np.full(11, want_ms), rel=0.01)
    # (that the wall clock really waits out the delays is tests/test_header.py's LinkLayer test)


def test_world_size_must_match_topology(synth11, tmp_path):
    proc = torchrun(3, *gaia_args(synth11, tmp_path / "run", "train.rounds=2"), timeout=200)
    assert proc.returncode != 0
    assert "topology 'gaia' has 11 silos but torchrun started 3 processes" in proc.stderr


def test_two_agents_form_one_federation(synth11, gaia_run, tmp_path):
    """Two torchrun agents (6 + 5 silos, c10d rendezvous on loopback) train exactly like one agent."""
    import subprocess
    import sys

    from conftest import free_port

    run_dir = tmp_path / "run"
    port = free_port()
    procs = []
    for nproc in (6, 5):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node", str(nproc),
               "--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}", "--rdzv-id", "dfl-test",
               "-m", "dfl.silo", *gaia_ring_args(synth11, run_dir)]
        procs.append(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                      env={**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}))
    outs = [p.communicate(timeout=400) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    assert np.abs(final_params(run_dir) - final_params(gaia_run)).max() < 1e-5
    hosts = {json.loads((run_dir / "silos" / f"silo_{r:02d}.process.json").read_text())["pid"] for r in range(11)}
    assert len(hosts) == 11
