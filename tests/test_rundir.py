"""One run per run directory: the lock, the fresh-run guard, config-checked resume, retention under skew."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from dfl import checkpoint, cli, config, rundir
from dfl.errors import DflError

from conftest import REPO, SQUARE, errors, torchrun


def hold_lock(run_dir, *, start_at: float | None = None) -> subprocess.Popen:
    """A process that claims ``run_dir`` (at ``start_at``, if given) and then sleeps; prints ok or the error."""
    code = ("import sys, time\nfrom dfl import rundir\n"
            f"t = {start_at!r}\n"
            "if t: time.sleep(max(0.0, t - time.time()))\n"
            f"try:\n    lock = rundir.claim({str(run_dir)!r}, attempts=1)\n"
            "except Exception as exc:\n    print('refused', exc, flush=True); sys.exit(3)\n"
            "print('ok', flush=True)\ntime.sleep(60)\n")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def test_lock_is_held_while_the_holder_lives_and_freed_when_it_dies(tmp_path):
    holder = hold_lock(tmp_path)
    assert holder.stdout.readline().strip() == "ok"
    try:
        with pytest.raises(DflError, match=f"in use by another federation \\(pid {holder.pid}\\)"):
            rundir.claim(tmp_path, attempts=2)
        assert rundir.holder(tmp_path) == holder.pid
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert rundir.holder(tmp_path) is None  # nothing stale left by a killed holder
    lock = rundir.claim(tmp_path)
    assert (tmp_path / ".lock").read_text().strip() == str(os.getpid())
    lock.release()


def test_simultaneous_claims_have_one_winner(tmp_path):
    start = time.time() + 3.0  # after every interpreter has started
    procs = [hold_lock(tmp_path, start_at=start) for _ in range(4)]
    try:
        answers = sorted(p.stdout.readline().split()[0] for p in procs)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert answers == ["ok", "refused", "refused", "refused"]


def write_old_run(run_dir, rounds=(249, 299)):
    """The leftovers of another, longer run in the same folder."""
    (run_dir / "silos").mkdir(parents=True)
    (run_dir / "silos" / "silo_00.jsonl").write_text('{"round": 299}\n')
    (run_dir / "metrics.jsonl").write_text('{"round": 299, "rmse": 0.1}\n')
    (run_dir / "torchrun.log").write_text("old\n")
    for rank in range(4):
        for r in rounds:
            path = checkpoint.path_for(run_dir, rank, r)
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"round": r, "model": "dronet"}, path)


def test_fresh_run_refuses_another_runs_folder_before_starting(tmp_path, capsys):
    run_dir = tmp_path / "run"
    write_old_run(run_dir)
    with pytest.raises(DflError) as err:
        cli.main(["run", str(REPO / "launch" / "demo.yaml"), "--set", f"output.dir={run_dir}"])
    text = str(err.value)
    assert text.startswith(f"{run_dir} holds another run (metrics.jsonl, checkpoints/, silos/)")
    assert f"dfl run --resume {run_dir}" in text and "--overwrite" in text
    assert "starting" not in capsys.readouterr().err  # no process was started


def test_clear_removes_the_old_state_and_keeps_the_launch_log(tmp_path):
    write_old_run(tmp_path)
    rundir.clear(tmp_path)
    assert rundir.previous_state(tmp_path) == []
    assert (tmp_path / "torchrun.log").read_text() == "old\n"


@pytest.mark.parametrize("sets, message", [
    (["eval.silos=[0, 11]"], r"eval.silos lists \[0, 11\]; silos are 0..10"),
    (["data.format=dronet", "data.root=FILE"], r"data.root .* is a file"),
    (["data.format=dronet", "data.root=MISSING"], r"data.train: .*training does not exist"),
])
def test_launcher_checks_what_a_silo_would_before_starting(tmp_path, capsys, sets, message):
    (tmp_path / "file").write_text("not a folder")
    sets = [s.replace("FILE", str(tmp_path / "file")).replace("MISSING", str(tmp_path / "none")) for s in sets]
    with pytest.raises(DflError, match=message):
        cli.main(["run", str(REPO / "launch" / "demo.yaml"), "--set", f"output.dir={tmp_path / 'run'}",
                  *[x for kv in sets for x in ("--set", kv)]])
    assert not (tmp_path / "run").exists()


def saved(run_dir, rank, r, ident):
    checkpoint.save(run_dir, rank, r, ident, {"params": torch.zeros(2)}, keep=2, reached_by_all=r - 11)


def test_retention_keeps_a_round_every_silo_has_under_skew(tmp_path):
    """Ring of 11 (diameter 10): silo 0 runs 10 rounds ahead of silo 1 with a checkpoint every round, keep=2."""
    ident = {"model": "dronet", "num_parameters": 2, "topology": "t", "overlay": "ring", "num_silos": 2}
    for r in range(30):
        saved(tmp_path, 0, r, ident)
    for r in range(20):
        saved(tmp_path, 1, r, ident)
    # 18 was reached by every silo when 29 was saved; what is newer may be the anchor of a later save
    assert checkpoint.rounds_on_disk(tmp_path, 0) == list(range(18, 30))
    assert checkpoint.rounds_on_disk(tmp_path, 1) == list(range(8, 20))
    assert checkpoint.last_complete_round(tmp_path, ident) == 19
    # without the bound, keep=2 leaves no round in common and resume would have nothing
    for rank, last in ((0, 30), (1, 20)):
        checkpoint.save(tmp_path, rank, last, ident, {"params": torch.zeros(2)}, keep=2)
    assert checkpoint.last_complete_round(tmp_path, ident) is None


def test_resume_refuses_another_config_by_name(tmp_path):
    base = config.load_config(REPO / "launch" / "demo.yaml")
    ident = {"model": "dronet", "num_parameters": 2, "topology": "t", "overlay": "ring", "num_silos": 1}
    checkpoint.save(tmp_path, 0, 4, {**ident, **checkpoint.config_identity(base)}, {"p": 1}, keep=2)
    other = config.load_config(REPO / "launch" / "demo.yaml", ["train.lr=0.5", "train.seed=3", "output.dir=x"])
    with pytest.raises(checkpoint.CheckpointMismatch,
                       match=r"written with another config: train.lr 0.001 there, 0.5 here; train.seed 0 there, 3 here$"):
        checkpoint.last_complete_round(tmp_path, {**ident, **checkpoint.config_identity(other)})
    # output, eval, checkpoint and comm settings may change on resume
    same = config.load_config(REPO / "launch" / "demo.yaml", ["output.dir=y", "eval.every=7", "comm.timeout_s=9"])
    assert checkpoint.last_complete_round(tmp_path, {**ident, **checkpoint.config_identity(same)}) == 4


def square_sets(root, run_dir, *more):
    sets = [f"topology.name={SQUARE}", f"data.root={root}", "data.input_size=32", "data.synth_frames=48",
            "data.synth_test_frames=32", "model.name=dronet", "train.rounds=6", "eval.every=3", "checkpoint.every=2",
            "links.mode=none", f"output.dir={run_dir}", *more]
    return [x for kv in sets for x in ("--set", kv)]


@pytest.mark.slow
def test_overwrite_then_resume_checks(synth4, tmp_path):
    """--overwrite clears an old run's checkpoints; a resume with another lr, or with no common round, is refused."""
    run_dir = tmp_path / "run"
    write_old_run(run_dir)
    proc = torchrun(4, "--config", str(REPO / "launch" / "demo.yaml"), *square_sets(synth4, run_dir), "--overwrite")
    assert proc.returncode == 0, errors(proc)
    # none of the old 249/299; 1 stays as the round every silo had reached (ring of 4: diameter 3)
    assert all(checkpoint.rounds_on_disk(run_dir, r) == [1, 3, 5] for r in range(4))
    assert json.loads((run_dir / "summary.json").read_text())["round"] == 5

    changed = torchrun(4, "--resume", str(run_dir), "--set", "train.lr=0.5")
    assert changed.returncode != 0
    assert "was written with another config: train.lr 0.001 there, 0.5 here" in changed.stderr

    for path in checkpoint.silo_dir(run_dir, 1).iterdir():
        path.unlink()
    lost = torchrun(4, "--resume", str(run_dir))
    assert lost.returncode != 0
    assert ("no round is checkpointed on every silo (newest per silo: silo 0: 5, silo 1: none, silo 2: 5, silo 3: 5); "
            "refusing to restart from round 0") in lost.stderr
