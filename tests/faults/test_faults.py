"""Faults on real torchrun runs: a killed silo, a resumed run, a silent silo."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
import torch

from dfl.runlog import read_jsonl

from conftest import REPO, SQUARE, errors, torchrun

pytestmark = pytest.mark.slow

ROUNDS = 8


def square_args(root, run_dir, *more):
    sets = [f"topology.name={SQUARE}", "topology.overlay=mst", f"data.root={root}", "data.input_size=32",
            "data.synth_frames=48", "data.synth_test_frames=32", "model.name=dronet", f"train.rounds={ROUNDS}",
            "eval.every=4", "checkpoint.every=2", "checkpoint.keep=8", "links.mode=none", "comm.timeout_s=5",
            f"output.dir={run_dir}", *more]
    return ["--config", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)]]


def final_params(run_dir, round=ROUNDS - 1):
    return np.stack([torch.load(run_dir / "checkpoints" / f"silo_{r:02d}" / f"round_{round:06d}.pt",
                                weights_only=True)["params"].numpy() for r in range(4)])


@pytest.fixture(scope="module")
def uninterrupted(synth4, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("clean") / "run"
    proc = torchrun(4, *square_args(synth4, run_dir))
    assert proc.returncode == 0, errors(proc)
    return run_dir


def test_killed_run_resumes_to_the_same_parameters(synth4, uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    killed = torchrun(4, *square_args(synth4, run_dir), env={"DFL_FAULT": "kill:2:4"})
    assert killed.returncode != 0
    # torchrun tears the group down at once; a neighbour that noticed first names the dead silo
    assert "lost silo 2 (C)" in killed.stderr or "Signal 9 (SIGKILL)" in killed.stderr
    resumed = torchrun(4, "--resume", str(run_dir))
    assert resumed.returncode == 0, errors(resumed)
    found = re.search(r"resuming \S+ after round (\d+)", resumed.stderr)
    assert found, errors(resumed)
    # killed after round 4 with checkpoint.every=2: at most one checkpoint period of work is lost
    assert 0 <= 4 - int(found.group(1)) <= 2
    assert np.abs(final_params(run_dir) - final_params(uninterrupted)).max() < 1e-5
    rows = read_jsonl(run_dir / "silos" / "silo_00.jsonl")
    assert [r["round"] for r in rows] == list(range(ROUNDS))  # no duplicates from the lost rounds


def test_max_restarts_recovers_from_sigkill(synth4, uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    proc = torchrun(4, *square_args(synth4, run_dir), env={"DFL_FAULT": "kill:1:4"},
                    extra=("--max-restarts", "1"))
    assert proc.returncode == 0, errors(proc)
    assert "DFL_FAULT: kill after round 4" in proc.stderr
    assert np.abs(final_params(run_dir) - final_params(uninterrupted)).max() < 1e-5


def test_silent_silo_fails_its_neighbours_in_time(synth4, tmp_path):
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    proc = torchrun(4, *square_args(synth4, run_dir), env={"DFL_FAULT": "stop:3:2"}, timeout=300)
    elapsed = time.monotonic() - t0
    assert proc.returncode != 0
    assert "no message from silo 3 (D) in round 3 within 5 s (the peer is silent)" in proc.stderr
    assert elapsed < 150
    # nothing half-written: every checkpoint on disk loads
    files = [p for p in (run_dir / "checkpoints").rglob("*") if p.is_file()]
    assert files
    for path in files:
        assert path.suffix == ".pt" and not path.name.startswith("."), path
        torch.load(path, weights_only=True)
