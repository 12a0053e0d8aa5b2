"""Shared fixtures: a small synthetic driving set, made once per test session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

REPO = Path(__file__).resolve().parents[1]
SQUARE = REPO / "tests" / "data" / "square.gml"  # a 4-silo topology for quick federations


@pytest.fixture(scope="session")
def synth11(tmp_path_factory) -> Path:
    """11 silos x 48 frames of 32x32 synthetic driving, plus 64 test frames."""
    from dfl.data import synth

    root = tmp_path_factory.mktemp("synth") / "synth-32-11"
    synth.generate(root, silos=11, frames=48, size=32, seed=0, test_frames=64)
    return root


@pytest.fixture(scope="session")
def synth4(tmp_path_factory) -> Path:
    """4 silos x 48 frames of 32x32 synthetic driving, plus 32 test frames (for SQUARE)."""
    from dfl.data import synth

    root = tmp_path_factory.mktemp("synth4") / "synth-32-4"
    synth.generate(root, silos=4, frames=48, size=32, seed=0, test_frames=32)
    return root


def torchrun(nproc: int, *args: str, env: dict | None = None, timeout: float = 400,
             extra: tuple[str, ...] = (), module: str = "dfl.silo",
             launcher: str = "dfl.torchrun") -> subprocess.CompletedProcess:
    """Run ``python -m LAUNCHER --standalone --nproc-per-node N [extra] -m MODULE ARGS`` and capture it: dfl's
    forking torchrun by default, ``torch.distributed.run`` for plain torchrun."""
    cmd = [sys.executable, "-m", launcher, "--standalone", "--nproc-per-node", str(nproc),
           *extra, "-m", module, *args]
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full_env, cwd=REPO)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def checkpointed_params(run_dir: Path, round: int, silos: int):
    """Every silo's checkpointed payload after ``round``, stacked (silo, value) as a numpy array."""
    import numpy as np
    import torch

    return np.stack([torch.load(run_dir / "checkpoints" / f"silo_{r:02d}" / f"round_{round:06d}.pt",
                                weights_only=True)["params"].numpy() for r in range(silos)])


def silos_under(proc: subprocess.Popen, ready, *, what: str, silos: int = 4, timeout_s: float = 240,
                poll_s: float = 0.5) -> list:
    """Wait until ``ready()`` while ``proc`` runs (failing the test if it exits or ``timeout_s`` passes), then return
    every process below it (psutil), after checking that ``silos`` of them are the silos, by name."""
    import time

    import psutil

    deadline = time.monotonic() + timeout_s
    while not ready():
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(what)
        time.sleep(poll_s)
    below = psutil.Process(proc.pid).children(recursive=True)
    assert sorted(p.name() for p in below if p.name().startswith("silo_")) == [f"silo_{r:02d}" for r in range(silos)]
    return below


def errors(proc: subprocess.CompletedProcess) -> str:
    """The silos' own error lines from a torchrun run (torchrun's report buries them)."""
    lines = [line for line in proc.stderr.splitlines() if "error:" in line or "ERROR" in line]
    return "\n".join(lines) or proc.stderr[-2000:]
