"""Privacy by construction: each silo reads only its own folder, and what crosses a silo's boundary is audited."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dfl import config
from dfl.audit import read_comm, read_files
from dfl.data import load_frames
from dfl.errors import DflError
from dfl.flat import message_numel
from dfl.protocols import from_sums, residual_sums
from dfl.runlog import read_jsonl
from dfl.silodata import load_split_for_silos, preflight

from conftest import REPO, SQUARE, errors, torchrun

NAMES = ["A", "B", "C", "D"]  # the square topology's silos
ROUNDS = 6


def copy_frames(src, dst, rows):
    """A DroNet experiment holding ``rows`` of ``src`` (images and their label lines)."""
    (dst / "images").mkdir(parents=True)
    images = sorted((src / "images").iterdir())
    lines = (src / "sync_steering.txt").read_text().splitlines()
    header, body = lines[0], lines[1:]
    for k, i in enumerate(rows):
        shutil.copy(images[i], dst / "images" / f"frame_{k:05d}{images[i].suffix}")
    (dst / "sync_steering.txt").write_text("\n".join([header] + [body[i] for i in rows]) + "\n")


@pytest.fixture(scope="module")
def silo_tree(synth4, tmp_path_factory):
    """Each silo its own folder: its training sequence, and (silos A-C) an own test set; D has no test set."""
    root = tmp_path_factory.mktemp("local")
    test = synth4 / "testing" / "test"
    for rank, name in enumerate(NAMES):
        shutil.copytree(synth4 / "training" / f"silo_{rank:02d}", root / name / "training" / f"drive_{name}")
        if rank < 3:
            copy_frames(test, root / name / "testing" / f"test_{name}", range(8 * rank, 8 * rank + 8))
    return root


def local_overrides(tree, run_dir, *more):
    return [f"topology.name={SQUARE}", "data.format=dronet", f"data.root={tree}/{{name}}", "data.partition=local",
            "data.input_size=32", "model.name=dronet", f"train.rounds={ROUNDS}", "eval.every=3", "checkpoint.every=0",
            "links.mode=none", f"output.dir={run_dir}", *more]


def local_sets(tree, run_dir, *more):
    return [x for kv in local_overrides(tree, run_dir, *more) for x in ("--set", kv)]


def test_local_config_is_checked_before_starting(silo_tree, tmp_path):
    preflight(config.load_config(REPO / "launch" / "demo.yaml", local_overrides(silo_tree, tmp_path)), 4)
    bad = config.load_config(REPO / "launch" / "demo.yaml", local_overrides(tmp_path / "nowhere", tmp_path))
    with pytest.raises(DflError, match=r"silo 0 \(A\): .*nowhere/A/training does not exist"):
        preflight(bad, 4)


def test_one_process_view_pools_the_silos_own_test_sets(silo_tree, tmp_path):
    cfg = config.load_config(REPO / "launch" / "demo.yaml", local_overrides(silo_tree, tmp_path))
    parts, test, mean = load_split_for_silos(cfg, 4)
    assert [len(p) for p in parts] == [48, 48, 48, 48] and len(test) == 24
    assert mean == pytest.approx(float(np.mean(np.concatenate([p.angles for p in parts]))))


@pytest.mark.slow
def test_silos_read_only_their_own_folders_and_send_only_the_model(silo_tree, tmp_path):
    """A real 4-silo federation on local data under DFL_AUDIT: every file each silo opened is in its own folder
    (or is code), and every byte it sent is its model to its out-neighbours or a documented aggregate."""
    run_dir, audit_dir = tmp_path / "run", tmp_path / "audit"
    proc = torchrun(4, "--config", str(REPO / "launch" / "demo.yaml"), *local_sets(silo_tree, run_dir),
                    env={"DFL_AUDIT": str(audit_dir)})
    assert proc.returncode == 0, errors(proc)

    # -- files: a silo opens its own folder and nothing of the others'
    for rank, name in enumerate(NAMES):
        opened = {p for p in read_files(audit_dir / f"silo_{rank:02d}.files.txt") if p.startswith(str(silo_tree))}
        own = str(silo_tree / name)
        assert any(p.startswith(own + "/training/") for p in opened), f"silo {rank} read none of its own frames"
        assert all(p == own or p.startswith(own + "/") for p in opened), sorted(p for p in opened
                                                                               if not p.startswith(own))

    # -- metrics: the global protocol pools the own test sets (A-C, 24 frames) from sums
    summary = json.loads((run_dir / "summary.json").read_text())
    train = [load_frames(silo_tree / n / "training", size=32).angles for n in NAMES]
    tests = [load_frames(silo_tree / n / "testing", size=32).angles for n in NAMES[:3]]
    mean = float(np.mean(np.concatenate(train)))
    want_constant = from_sums(sum(residual_sums(t, np.full(len(t), mean)) for t in tests))[0]
    assert summary["constant_rmse"] == pytest.approx(want_constant, rel=1e-6)
    assert np.isfinite(summary["rmse"]) and np.isfinite(summary["per_silo_rmse"])

    # -- bytes: point to point, exactly rounds x out-degree x message; collectives only the documented ones
    rows = [read_jsonl(run_dir / "silos" / f"silo_{r:02d}.jsonl") for r in range(4)]
    message_bytes = message_numel(summary["num_parameters"]) * 4
    out_degree = 1  # the ring
    for rank in range(4):
        comm = read_comm(audit_dir / f"silo_{rank:02d}.comm.jsonl")
        sent = [c for c in comm if c["op"] in ("isend", "send")]
        assert {c["caller"] for c in sent} == {"dfl.comm:Mixer._send_now"}  # the only sender of messages
        assert sum(c["bytes"] for c in sent) == ROUNDS * out_degree * message_bytes
        assert sum(r["bytes_sent"] for r in rows[rank]) == ROUNDS * out_degree * message_bytes
        collectives = {}
        for c in comm:
            if c["op"] not in ("isend", "send", "irecv", "recv"):
                collectives.setdefault((c["op"], c["caller"]), []).append(c["bytes"])
        evals = ROUNDS // 3
        model_values = summary["num_parameters"] + 1  # the weighted parameters and the weight
        assert collectives == {
            ("all_reduce", "dfl.silo:Silo._baseline"): [16, 40],
            ("all_reduce", "dfl.evaluate:federated_average"): [4 * model_values, 16] * evals,
            ("all_reduce", "dfl.silo:Silo.evaluate"): [96] * evals,
            **{k: v for k, v in collectives.items() if k[0] == "barrier"},
        }, collectives
        assert all(b == 0 for k, v in collectives.items() if k[0] == "barrier" for b in v)


@pytest.mark.slow
def test_evaluator_alone_scores_the_shared_test_set(silo_tree, synth4, tmp_path):
    run_dir, audit_dir = tmp_path / "run", tmp_path / "audit"
    shared = synth4 / "testing"
    proc = torchrun(4, "--config", str(REPO / "launch" / "demo.yaml"),
                    *local_sets(silo_tree, run_dir, f"eval.shared_test={shared}", "eval.evaluator=2"),
                    env={"DFL_AUDIT": str(audit_dir)})
    assert proc.returncode == 0, errors(proc)
    for rank in range(4):
        opened = read_files(audit_dir / f"silo_{rank:02d}.files.txt")
        assert any(p.startswith(str(shared)) for p in opened) == (rank == 2), rank
    from dfl.evaluate import score
    from dfl.models import load_model

    summary = json.loads((run_dir / "summary.json").read_text())
    test = load_frames(shared, size=32)
    model, _ = load_model(run_dir / "model.pt")
    assert summary["rmse"] == pytest.approx(score(model, test)["rmse"], rel=1e-5)
    mean = float(np.mean(np.concatenate([load_frames(silo_tree / n / "training", size=32).angles for n in NAMES])))
    assert summary["constant_rmse"] == pytest.approx(float(np.sqrt(np.mean((test.angles - mean) ** 2))), rel=1e-5)
