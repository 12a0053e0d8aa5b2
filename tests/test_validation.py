"""``data.validation``: every method scores held-out frames at each evaluation and delivers its best-scoring model.

The validation folder here is the test folder itself (a symlink), so each evaluation's validation RMSE must equal
its test RMSE: that pins down that the validation score is the evaluated model's. The selection is then checked
against the rows the run logged.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from dfl import cll, config
from dfl.errors import DflError
from dfl.evaluate import score
from dfl.models import load_model
from dfl.runlog import read_jsonl
from dfl.silodata import read_split

from conftest import REPO, SQUARE, errors, torchrun

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def held_out(synth4, tmp_path_factory):
    """synth4 as recorded DroNet-layout data, with a validation/ folder beside training/ and testing/."""
    root = tmp_path_factory.mktemp("held-out") / "data"
    root.mkdir()
    for name, target in (("training", "training"), ("testing", "testing"), ("validation", "testing")):
        (root / name).symlink_to(synth4 / target, target_is_directory=True)
    return root


def sets(root, run_dir, rounds: int, *more: str) -> list[str]:
    pairs = [f"topology.name={SQUARE}", "data.format=dronet", f"data.root={root}", "data.validation=validation",
             "data.input_size=32", "model.name=dronet", f"train.rounds={rounds}", "eval.every=2",
             f"output.dir={run_dir}", *more]
    return ["--config", str(REPO / "launch" / "demo.yaml"), *[x for kv in pairs for x in ("--set", kv)]]


def check_selection(run_dir, key: str, last: int) -> dict:
    """Every evaluation scored on validation; summary and model.pt are the lowest-val_rmse one; returns the summary."""
    rows = read_jsonl(run_dir / "metrics.jsonl")
    assert len(rows) >= 3
    for r in rows:
        assert math.isfinite(r["val_rmse"]) and r["val_rmse"] == pytest.approx(r["rmse"], rel=1e-6), r
    best = min(rows, key=lambda r: r["val_rmse"])  # the first of equals, as the run keeps it
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["selected_by"] == "validation"
    assert summary[key] == best[key] and summary["rmse"] == best["rmse"] and summary["val_rmse"] == best["val_rmse"]
    assert summary["final"][key] == last and summary["final"]["rmse"] == rows[-1]["rmse"]
    saved = torch.load(run_dir / "model.pt", weights_only=True)
    assert saved["round"] == best[key], {k: v for k, v in saved.items() if k != "state_dict"}
    # and the weights are that evaluation's: the saved model scores the chosen row's test RMSE again
    model, _ = load_model(run_dir / "model.pt")
    test = read_split(config.load_config(run_dir / "config.yaml"), "testing")
    assert score(model, test)["rmse"] == pytest.approx(best["rmse"], rel=1e-5)
    return summary


def test_dfl_delivers_the_round_best_on_validation(held_out, tmp_path):
    run_dir = tmp_path / "run"
    proc = torchrun(4, *sets(held_out, run_dir, 12))
    assert proc.returncode == 0, errors(proc)
    check_selection(run_dir, "round", 11)
    from dfl.status import read_status

    assert read_status(run_dir)["state"] == "finished"  # by its last evaluation, whichever round it delivers


def test_sfl_delivers_the_round_best_on_validation(held_out, tmp_path):
    run_dir = tmp_path / "run"
    proc = torchrun(5, *sets(held_out, run_dir, 8), module="dfl.sfl")
    assert proc.returncode == 0, errors(proc)
    check_selection(run_dir, "round", 7)


def test_cll_delivers_the_step_best_on_validation(held_out, tmp_path):
    run_dir = tmp_path / "run"
    cfg = config.load_config(REPO / "launch" / "demo.yaml", sets(held_out, run_dir, 1)[3::2])
    summary = cll.train_cll(cfg, steps=12, eval_every=2)
    assert check_selection(run_dir, "step", 12)["step"] == summary["step"]


def test_without_validation_the_last_evaluation_is_delivered(held_out, tmp_path):
    run_dir = tmp_path / "run"
    cfg = config.load_config(REPO / "launch" / "demo.yaml", [*sets(held_out, run_dir, 1)[3::2], "data.validation=null"])
    summary = cll.train_cll(cfg, steps=4, eval_every=2)
    rows = read_jsonl(run_dir / "metrics.jsonl")
    assert summary["selected_by"] == "last" and summary["step"] == 4 and "val_rmse" not in rows[-1]
    assert summary["rmse"] == rows[-1]["rmse"] and "final" not in summary


@pytest.mark.parametrize("setting, message", [
    (["data.format=synth"], "data.validation 'validation': a validation folder is read beside data.train"),
    (["data.partition=local", "data.silos=[a, b, c, d]"], "not data.partition local"),
    (["data.validation=testing"], "must be a folder of its own under data.root, not data.train"),
    (["data.validation=./training/"], "must be a folder of its own"),
    (["data.validation=."], "must be a folder of its own"),
])
def test_validation_needs_recorded_data_in_one_folder(held_out, tmp_path, setting, message):
    with pytest.raises(DflError, match=message):
        config.load_config(REPO / "launch" / "demo.yaml", [*sets(held_out, tmp_path / "run", 1)[3::2], *setting])


def test_a_missing_validation_folder_is_one_line_before_any_silo_starts(held_out, tmp_path):
    from dfl.silodata import preflight

    cfg = config.load_config(REPO / "launch" / "demo.yaml",
                             [*sets(held_out, tmp_path / "run", 1)[3::2], "data.validation=nowhere"])
    with pytest.raises(DflError, match=f"data.validation: {held_out / 'nowhere'} does not exist"):
        preflight(cfg, 4)


def test_the_validation_folder_is_outside_the_hash_a_resume_checks(held_out, tmp_path):
    from dfl.checkpoint import config_identity

    base = sets(held_out, tmp_path / "run", 1)[3::2]
    with_it = config.load_config(REPO / "launch" / "demo.yaml", base)
    without = config.load_config(REPO / "launch" / "demo.yaml", [*base, "data.validation=null"])
    other_root = config.load_config(REPO / "launch" / "demo.yaml", [*base, f"data.root={tmp_path}"])
    assert config_identity(with_it)["config_hash"] == config_identity(without)["config_hash"]
    assert config_identity(with_it)["config_hash"] != config_identity(other_root)["config_hash"]  # data still counts


def test_the_one_process_simulation_chooses_as_dfl_run_does(held_out, tmp_path):
    from dfl.simulate import simulate

    run_dir = tmp_path / "sim"
    run_dir.mkdir()
    cfg = config.load_config(REPO / "launch" / "demo.yaml", sets(held_out, run_dir, 12)[3::2])
    summary = simulate(cfg, run_dir)
    rows = read_jsonl(run_dir / "metrics.jsonl")
    assert [r["round"] for r in rows] == [1, 3, 5, 7, 9, 11]
    for r in rows:
        assert r["val_rmse"] == pytest.approx(r["rmse"], rel=1e-6), r  # validation is the test folder here
    best = min(rows, key=lambda r: r["val_rmse"])
    assert json.loads((run_dir / "summary.json").read_text()) == summary
    assert summary["selected_by"] == "validation" and summary["round"] == best["round"]
    assert summary["rmse"] == best["rmse"] and summary["final"]["round"] == 11
    assert summary["final"]["rmse"] == rows[-1]["rmse"]
    without = simulate(config.load_config(REPO / "launch" / "demo.yaml",
                                          [*sets(held_out, run_dir, 2)[3::2], "data.validation=null"]))
    assert without["selected_by"] == "last" and without["round"] == 1 and "val_rmse" not in without
