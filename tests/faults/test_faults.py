"""Faults on real torchrun runs: a killed silo, a resumed run, a silent silo."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
import torch

from dfl.runlog import read_jsonl

from conftest import REPO, SQUARE, checkpointed_params, errors, silos_under, torchrun

pytestmark = pytest.mark.slow

ROUNDS = 8


def square_args(root, run_dir, *more):
    sets = [f"topology.name={SQUARE}", "topology.overlay=mst", f"data.root={root}", "data.input_size=32",
            "data.synth_frames=48", "data.synth_test_frames=32", "model.name=dronet", f"train.rounds={ROUNDS}",
            "eval.every=4", "checkpoint.every=2", "checkpoint.keep=8", "links.mode=none", "comm.timeout_s=5",
            f"output.dir={run_dir}", *more]
    return ["--config", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)]]


def final_params(run_dir, round=ROUNDS - 1):
    return checkpointed_params(run_dir, round, 4)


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
    # torchrun tears the group down at once; a neighbour that noticed first names the dead silo, and dfl.torchrun
    # lists every process's exit: silo 2's is SIGKILL's
    assert "lost silo 2 (C)" in killed.stderr or "Signal 9 (SIGKILL)" in killed.stderr \
        or re.search(r"^dfl\.torchrun: rank 2 \(pid \d+\) exitcode -9$", killed.stderr, re.M), errors(killed)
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


def test_used_up_restarts_end_with_the_summary(synth4, tmp_path):
    run_dir = tmp_path / "run"
    proc = dfl_run("run", *square_args(synth4, run_dir)[1:], "--max-restarts", "1",
                   env={"DFL_FAULT": "kill:1:2:always"})
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode != 0
    lines = stderr.splitlines()
    assert "dfl: the federation failed (torchrun exit code 1, after 1 restart(s))." in lines
    assert "dfl:   first failure: silo 1 (B) was killed by SIGKILL after round 2" in lines
    assert stderr.count("DFL_FAULT: kill after round 2") == 2  # once per attempt
    assert "dfl:   complete checkpoints: round 1 on every silo" in lines


def test_silent_silo_fails_its_neighbours_in_time(synth4, tmp_path):
    """SIGSTOP drill through ``dfl run``: the neighbours time out in time, and the summary names the silent silo."""
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    proc = dfl_run("run", *square_args(synth4, run_dir)[1:], env={"DFL_FAULT": "stop:3:2"})
    _, stderr = proc.communicate(timeout=300)
    elapsed = time.monotonic() - t0
    assert proc.returncode != 0
    assert "no message from silo 3 (D) in round 3 within 5 s (the peer is silent)" in stderr
    assert elapsed < 150
    # torchrun reports a neighbour that gave up as its "root cause"; the summary names the silo that went silent
    assert ("dfl:   first failure: silo 3 (D) went silent after round 2: its neighbours timed out waiting for it, "
            "and torchrun then killed it (SIGKILL)") in stderr.splitlines()
    assert "complete checkpoints: round 1 on every silo" in stderr
    # nothing half-written: every checkpoint on disk loads
    files = [p for p in (run_dir / "checkpoints").rglob("*") if p.is_file()]
    assert files
    for path in files:
        assert path.suffix == ".pt" and not path.name.startswith("."), path
        torch.load(path, weights_only=True)


# ---- what an operator sees: the failure summary and dfl status -------------------------------


def dfl_run(*args, env=None, timeout=300):
    """``python -m dfl.cli ARGS`` as a user types it, in the background."""
    import os
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-m", "dfl.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})


def dfl_status(run_dir):
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "dfl.cli", "status", str(run_dir), "--json"], capture_output=True,
                          text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_killed_federation_ends_with_a_summary_and_status_follows_it(synth4, tmp_path):
    """SIGKILL drill through ``dfl run``: running status with a time estimate, then a short summary naming the silo,
    its round, the complete checkpoint and the resume command; torchrun's report in a file; then a resumed finish."""
    run_dir = tmp_path / "run"
    rounds = 40
    # a slow emulated core link (about 0.33 s a round) so there is time to look at the live run
    sets = [f"topology.name={SQUARE}", f"data.root={synth4}", "data.input_size=32", "data.synth_frames=48",
            "data.synth_test_frames=32", "model.name=dronet", f"train.rounds={rounds}", "eval.every=10",
            "checkpoint.every=5", "checkpoint.keep=2", "links.core_gbps=0.03", "comm.timeout_s=20",
            f"output.dir={run_dir}"]
    proc = dfl_run("run", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)],
                   env={"DFL_FAULT": "kill:2:32"})
    live = None
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(1.0)
        if (run_dir / "config.yaml").exists() and live is None:
            st = dfl_status(run_dir)
            if st["state"] == "running" and st["eta_s"] is not None and (st["slowest_round"] or 0) >= 5:
                live = st
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode != 0

    assert live is not None, "never saw the run as running with a time estimate"
    left = rounds - 1 - live["slowest_round"]
    assert live["eta_s"] == pytest.approx(left * 0.33, rel=1.0) and live["eta_s"] > 0
    assert [s["name"] for s in live["silos"]] == ["A", "B", "C", "D"]

    summary = [line for line in stderr.splitlines() if line.startswith("dfl:   ")]
    assert "dfl:   first failure: silo 2 (C) was killed by SIGKILL after round 32" in summary
    assert "dfl:   complete checkpoints: round 29 on every silo" in summary
    assert f"dfl:   resume with: dfl run --resume {run_dir}" in summary
    assert f"dfl:   torchrun's full report: {run_dir / 'torchrun.log'}" in summary
    # torchrun's own report is in the file, not on the terminal
    assert "ChildFailedError" not in stderr and "Root Cause" not in stderr and "Traceback" not in stderr
    assert "Root Cause (first observed failure)" in (run_dir / "torchrun.log").read_text()
    assert "[silo 02] WARNING DFL_FAULT: kill after round 32" in stderr  # the silos' own lines still show

    killed = dfl_status(run_dir)
    assert killed["state"] == "failed" and killed["detail"] == "silo 2 (C) was killed by SIGKILL after round 32"
    assert killed["complete_checkpoint"] == 29 and killed["resume"] == f"dfl run --resume {run_dir}"
    assert killed["silos"][2]["round"] == 32 and killed["eta_s"] is None

    resumed = dfl_run("run", "--resume", str(run_dir))
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    done = dfl_status(run_dir)
    assert done["state"] == "finished" and done["slowest_round"] == rounds - 1 and done["resume"] is None
    assert done["complete_checkpoint"] == rounds - 1 and done["latest_eval"]["round"] == rounds - 1
    assert all(s["round"] == rounds - 1 and s["rejected"] == 0 for s in done["silos"])
    text = subprocess_text(run_dir)
    assert "finished" in text.splitlines()[0] and "round 39 on every silo" in text


def test_sigterm_to_dfl_run_stops_every_silo_and_the_run_resumes(synth4, tmp_path):
    """``kill PID`` (a scheduler's or ``timeout``'s SIGTERM) reaches dfl alone: it stops torchrun and the silos
    with it, says so, exits 143, and the run resumes from its checkpoints."""
    import signal

    import psutil

    run_dir = tmp_path / "run"
    sets = [f"topology.name={SQUARE}", f"data.root={synth4}", "data.input_size=32", "data.synth_frames=48",
            "data.synth_test_frames=32", "model.name=dronet", "train.rounds=30", "eval.every=10",
            "checkpoint.every=5", "links.core_gbps=0.03", "comm.timeout_s=20", f"output.dir={run_dir}"]
    proc = dfl_run("run", str(REPO / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)])
    below = silos_under(proc, lambda: (run_dir / "config.yaml").exists()
                        and (dfl_status(run_dir)["slowest_round"] or 0) >= 6,
                        what="the federation never reached round 6", poll_s=1.0)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    assert "dfl: interrupted; the federation was stopped." in stderr
    assert f"dfl:   resume with: dfl run --resume {run_dir}" in stderr
    _, alive = psutil.wait_procs(below, timeout=30)
    assert alive == [], [p.cmdline() for p in alive]
    resumed = dfl_run("run", "--resume", str(run_dir))
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    assert dfl_status(run_dir)["state"] == "finished"


def subprocess_text(run_dir):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "dfl.cli", "status", str(run_dir)], capture_output=True, text=True,
                          cwd=REPO, timeout=60).stdout
