"""Compute slots (``runtime.compute_slots``, dfl.slots) and the forking launcher (dfl.torchrun).

Real POSIX semaphores shared by real processes; real federations through ``python -m dfl.torchrun``
(forked silos) and plain torchrun (fresh interpreters), compared on what they compute.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import pytest
import torch

from dfl import slots
from dfl.allocator import tuned
from dfl.errors import DflError
from dfl.runlog import read_jsonl
from dfl.torchrun import parse

from conftest import SQUARE, errors, torchrun


def unique_name(tag: str) -> str:
    return slots.semaphore_name(f"/tmp/dfl-test-{tag}", str(os.getpid()), str(time.time_ns()))


# ------------------------------------------------------------------ slot counts


def test_auto_is_one_slot_per_core_only_when_silos_outnumber_cores():
    assert slots.resolve("auto", silos_on_host=11, cores=2) == 2
    assert slots.resolve("auto", silos_on_host=2, cores=2) == 0  # a core each: nothing to share
    assert slots.resolve("auto", silos_on_host=4, cores=16) == 0
    assert slots.resolve(3, silos_on_host=11, cores=2) == 3
    assert slots.resolve(0, silos_on_host=11, cores=2) == 0
    assert slots.resolve(11, silos_on_host=11, cores=2) == 0  # as many slots as silos: no limit at all


def test_the_name_is_per_run_rendezvous_and_attempt():
    a = slots.semaphore_name("runs/a", "127.0.0.1:29500", "0")
    assert a == slots.semaphore_name("runs/a", "127.0.0.1:29500", "0") and a.startswith("/dfl-") and len(a) < 32
    assert len({a, slots.semaphore_name("runs/b", "127.0.0.1:29500", "0"),
                slots.semaphore_name("runs/a", "127.0.0.1:29501", "0"),
                slots.semaphore_name("runs/a", "127.0.0.1:29500", "1")}) == 4


@pytest.mark.parametrize("value", ["many", -1, 1.5, True])
def test_a_bad_setting_is_one_line_naming_the_key(value):
    from dfl.config import RuntimeConfig

    with pytest.raises(DflError, match="runtime.compute_slots must be auto or an integer >= 0"):
        RuntimeConfig(compute_slots=value)


# ------------------------------------------------------------------ the semaphore across processes


def _hold(name: str, out: str, rank: int, rounds: int, start) -> None:
    gate = slots.ComputeSlots(name, 0, create=False, timeout_s=30)
    start.wait()  # all five at once, so the slots are contended
    spans = []
    for _ in range(rounds):
        waited = gate.acquire()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.02:  # 20 ms of "compute" holding the slot
            pass
        spans.append((t0, time.monotonic(), waited))
        gate.release()
    gate.close()
    Path(out, f"{rank}.json").write_text(json.dumps(spans))


def test_at_most_k_processes_hold_a_slot_at_once_and_k_do(tmp_path):
    name = unique_name("k")
    owner = slots.ComputeSlots(name, 2, create=True, timeout_s=30)
    try:
        ctx = mp.get_context("spawn")
        start = ctx.Barrier(5)
        procs = [ctx.Process(target=_hold, args=(name, str(tmp_path), r, 8, start)) for r in range(5)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(60)
        assert [p.exitcode for p in procs] == [0] * 5
    finally:
        owner.unlink()
        owner.close()
    spans = [s for r in range(5) for s in json.loads((tmp_path / f"{r}.json").read_text())]
    events = sorted([(t0, 1) for t0, _, _ in spans] + [(t1, -1) for _, t1, _ in spans])
    running, peak = 0, 0
    for _, step in events:
        running += step
        peak = max(peak, running)
    assert peak == 2  # never three, and the two slots were used together
    assert sum(w for _, _, w in spans) > 0.1  # five processes, two slots: most rounds waited


def test_a_wait_longer_than_the_timeout_runs_without_a_slot(tmp_path, caplog):
    name = unique_name("t")
    gate = slots.ComputeSlots(name, 1, create=True, timeout_s=0.2)
    try:
        assert gate.acquire() < 0.1  # the one slot
        other = slots.ComputeSlots(name, 0, create=False, timeout_s=0.2)
        waited = other.acquire()  # none free: gives up after the timeout, holding nothing
        assert 0.15 < waited < 2.0 and "no compute slot free after 0.2 s" in caplog.text
        other.release()  # nothing to give back
        gate.release()
        assert other.acquire() < 0.1  # the slot is free again: exactly one was ever taken
        other.close()
    finally:
        gate.unlink()
        gate.close()


def test_the_name_is_gone_once_unlinked_and_a_stale_one_is_replaced():
    name = unique_name("u")
    stale = slots.ComputeSlots(name, 1, create=True, timeout_s=1)
    stale.acquire()  # a stale semaphore with its slot taken, as a killed run would leave it
    fresh = slots.ComputeSlots(name, 2, create=True, timeout_s=1)  # replaces it
    try:
        assert fresh.acquire() < 0.5 and fresh.acquire() < 0.5  # two free slots, not the stale one's none
        fresh.unlink()
        with pytest.raises(OSError, match="sem_open"):
            slots.ComputeSlots(name, 0, create=False, timeout_s=1)
        assert slots.open_slots(name, 0, create=False, timeout_s=1) is None  # logged, run goes on without
    finally:
        fresh.close()
        stale.close()


# ------------------------------------------------------------------ the forking launcher


def test_the_launcher_forks_only_silo_and_server_modules():
    args, module = parse(["--standalone", "--nproc-per-node", "4", "-m", "dfl.silo", "--config", "c.yaml",
                          "--set", "train.rounds=3"])
    assert module == "dfl.silo" and args.start_method == "forkserver" and args.run_path and not args.module
    assert args.training_script.endswith("dfl/forked.py")  # which hands over to the preloaded module's entry()
    assert args.training_script_args == ["dfl.silo", "--config", "c.yaml", "--set", "train.rounds=3"]
    assert parse(["--nproc-per-node", "3", "-m", "dfl.sfl", "--config", "c.yaml"])[1] == "dfl.sfl"
    for argv in (["--nproc-per-node", "4", "--start-method", "spawn", "-m", "dfl.silo"],  # asked for: kept
                 ["--nproc-per-node", "4", "-m", "dfl.cll"],
                 ["--nproc-per-node", "4", "train.py", "-m", "dfl.silo"]):  # a script; -m is its argument
        args, module = parse(argv)
        assert module is None and not args.run_path, argv


def _rows(run: Path) -> list[list[dict]]:
    return [read_jsonl(p) for p in sorted((run / "silos").glob("silo_*.jsonl"))]


@pytest.mark.slow
def test_forked_and_fresh_silos_train_the_same_model(tmp_path, synth4):
    """Four silos, forked by dfl.torchrun and as fresh interpreters: identical parameters, a process report
    that says which, the imports' memory shared when forked; one compute slot each time (rows log the wait)."""
    base = ("--config", "launch/demo.yaml", "--set", f"topology.name={SQUARE}", "--set", "data.format=synth",
            "--set", f"data.root={synth4}", "--set", "data.input_size=32", "--set", "data.synth_frames=48",
            "--set", "data.synth_test_frames=32", "--set", "train.rounds=4",
            "--set", "eval.every=4", "--set", "checkpoint.every=4", "--set", "links.mode=none",
            "--set", "runtime.compute_slots=1")
    semaphores = set(Path("/dev/shm").glob("sem.dfl-*"))
    runs = {}
    for launcher in ("dfl.torchrun", "torch.distributed.run"):
        run = tmp_path / launcher
        proc = torchrun(4, *base, "--set", f"output.dir={run}", launcher=launcher)
        assert proc.returncode == 0, errors(proc)
        runs[launcher] = run
    params = {k: [torch.load(p, weights_only=True)["params"]
                  for p in sorted(run.glob("checkpoints/silo_*/round_000003.pt"))] for k, run in runs.items()}
    assert len(params["dfl.torchrun"]) == 4
    for a, b in zip(params["dfl.torchrun"], params["torch.distributed.run"]):
        assert torch.equal(a, b)
    forked = [json.loads(p.read_text()) for p in sorted(runs["dfl.torchrun"].glob("silos/*.process.json"))]
    fresh = [json.loads(p.read_text()) for p in sorted(runs["torch.distributed.run"].glob("silos/*.process.json"))]
    assert all(r["preloaded"] and r["preloaded"]["cpu_s"] > 0.5 for r in forked)  # torch was imported once, there
    assert all(r["preloaded"] is None and r["imports_s"]["torch"] > 0 for r in fresh)
    assert all("torch" not in r["imports_s"] for r in forked)
    # dfl.torchrun starts its silos with glibc told to keep freed memory (dfl.allocator); plain torchrun does not
    assert all(r["glibc_tunables"] == {**os.environ, **tuned(os.environ)}.get("GLIBC_TUNABLES") for r in forked)
    if tuned(os.environ):  # unless the environment already names both settings, or opts out
        assert all("glibc.malloc.trim_threshold" in r["glibc_tunables"] for r in forked)
    assert all(r["glibc_tunables"] == os.environ.get("GLIBC_TUNABLES") for r in fresh)
    assert all(r["minor_faults"] > 0 for r in forked + fresh)
    uss = {k: sum(r["memory_mb"]["first_round"]["uss"] for r in rs) / 4 for k, rs in (("forked", forked),
                                                                                       ("fresh", fresh))}
    assert uss["forked"] < 0.6 * uss["fresh"], uss  # the imports' pages are shared, not held per silo
    for run in runs.values():
        rows = _rows(run)
        assert all("slot_wait_s" in r and r["slot_wait_s"] >= 0 for silo in rows for r in silo)
        assert sum(r["slot_wait_s"] for silo in rows for r in silo) > 0  # one slot, four silos: someone waited
    assert set(Path("/dev/shm").glob("sem.dfl-*")) <= semaphores  # each run removed its semaphore's name
