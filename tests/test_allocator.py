"""glibc's allocator settings for training processes (:mod:`dfl.allocator`): what is added to the environment,
and that a process started with them stops faulting its freed activations back in at every step."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from dfl import allocator
from dfl.allocator import MALLOC_TUNABLES, tuned

from conftest import REPO, SQUARE

OURS = ":".join(f"{k}={v}" for k, v in MALLOC_TUNABLES.items())


def test_both_settings_are_added_to_an_environment_without_any():
    assert tuned({}) == {"GLIBC_TUNABLES": OURS}
    assert tuned({"PATH": "/bin"}) == {"GLIBC_TUNABLES": OURS}


def test_the_users_own_tunables_are_kept_and_win():
    # another tunable of theirs stays, ours go after it
    assert tuned({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}) == {"GLIBC_TUNABLES": f"glibc.malloc.arena_max=2:{OURS}"}
    # one of ours they set themselves is theirs: only the other is added
    mine = "glibc.malloc.trim_threshold=131072"
    assert tuned({"GLIBC_TUNABLES": mine}) == \
        {"GLIBC_TUNABLES": f"{mine}:glibc.malloc.mmap_threshold={MALLOC_TUNABLES['glibc.malloc.mmap_threshold']}"}
    # both set: nothing to add, the variable is left alone
    both = "glibc.malloc.mmap_threshold=1:glibc.malloc.trim_threshold=2"
    assert tuned({"GLIBC_TUNABLES": both}) == {}


def test_opting_out_leaves_the_allocator_alone():
    assert tuned({allocator.OPT_OUT: "0"}) == {}
    assert tuned({allocator.OPT_OUT: "0", "GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}) == {}
    assert tuned({allocator.OPT_OUT: "1"}) == {"GLIBC_TUNABLES": OURS}  # anything but 0 keeps the tuning


STEPS = """
import json, resource, sys, torch
torch.set_num_threads(1)
from dfl.models import build
model = build("fadnet", (1, 64, 64))
opt = torch.optim.Adam(model.parameters(), 1e-3)
x, y = torch.randn(32, 1, 64, 64), torch.randn(32, 1)
def step():
    opt.zero_grad()
    out = model(x)
    ((out[0] if isinstance(out, tuple) else out) - y).pow(2).mean().backward()
    opt.step()
for _ in range(3):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(8):
    step()
print(json.dumps((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 8))
"""


def faults_per_step(env: dict[str, str]) -> float:
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", allocator.OPT_OUT)}
    proc = subprocess.run([sys.executable, "-c", STEPS], capture_output=True, text=True, cwd=REPO, timeout=300,
                          env={**base, "OMP_NUM_THREADS": "1", **env})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="GLIBC_TUNABLES is glibc's")
def test_a_tuned_process_reuses_the_memory_its_last_step_freed():
    default = faults_per_step({})
    kept = faults_per_step(tuned({}))
    # FADNet 64x64, batch 32: glibc's defaults give thousands of page faults a step (freed activations go back
    # to the kernel and come back as fresh zeroed pages); with the tuning a warm step takes next to none
    assert default > 500 and kept < default / 20, (default, kept)


@pytest.mark.slow
def test_dfl_run_starts_exec_d_silos_with_the_settings_too(synth4, tmp_path):
    """``dfl run --exec`` launches plain torchrun, which sets nothing itself: the settings come from dfl run."""
    run_dir = tmp_path / "run"
    sets = [f"topology.name={SQUARE}", "topology.overlay=ring", f"data.root={synth4}", "data.input_size=32",
            "data.synth_frames=48", "data.synth_test_frames=32", "model.name=dronet", "train.rounds=2",
            "eval.every=2", "checkpoint.every=0", "links.mode=none", f"output.dir={run_dir}"]
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", allocator.OPT_OUT)}
    proc = subprocess.run([sys.executable, "-m", "dfl.cli", "run", str(REPO / "launch" / "demo.yaml"), "--exec",
                           *[x for kv in sets for x in ("--set", kv)]], capture_output=True, text=True, cwd=REPO,
                          timeout=400, env={**env, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    reports = [json.loads(p.read_text()) for p in sorted((run_dir / "silos").glob("silo_*.process.json"))]
    assert len(reports) == 4
    assert all(r["preloaded"] is None for r in reports)  # fresh interpreters, not forked
    assert all(r["glibc_tunables"] == OURS for r in reports)
