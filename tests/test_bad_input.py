"""The bad-input catalogue: every malformed input gives one line naming the culprit.

Each case goes through a real entry point's ``main`` wrapped in ``run_cli`` (the
same path as the command line, without paying a process start per case) and
must exit non-zero with a single ``error:`` line on stderr and no traceback.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

from dfl import checkpoint, cli, export, overlay_cli
from dfl.data import throughput
from dfl.errors import DflError, run_cli
from dfl.models import build, save_model

from conftest import REPO

DATA = REPO / "tests" / "data"
HMB = DATA / "udacity_hmb3" / "HMB_3_sample"


def one_line_error(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        run_cli(main, argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------- config

CONFIG_CASES = {
    "unknown key": ("train:\n  roundz: 5\n", "unknown config key 'train.roundz'"),
    "unknown section": ("trian:\n  rounds: 5\n", "unknown config key 'trian'"),
    "wrong type": ("train:\n  rounds: ten\n", "train.rounds must be an integer"),
    "string boolean": ("links:\n  compute_ms: 'fast'\n", "links.compute_ms must be a number"),
    "negative rate": ("train:\n  lr: -0.001\n", "train.lr must be > 0"),
    "rounds 0": ("train:\n  rounds: 0\n", "train.rounds must be > 0"),
    "non-positive capacity": ("links:\n  core_gbps: 0\n", "links.core_gbps must be > 0"),
    "unknown overlay": ("topology:\n  overlay: hypercube\n", "topology.overlay must be one of"),
    "not YAML": ("train: [1, 2\n", "not valid YAML"),
    "unknown topology": ("topology:\n  name: atlantis\n", "unknown topology 'atlantis'"),
    "eval silo twice": ("eval:\n  silos: [1, 1]\n", "eval.silos lists silo 1 more than once"),
    "t_max 0": ("topology:\n  overlay: multigraph\n  t_max: 0\n", "topology.t_max must be an integer >= 1"),
    "unknown compression": ("comm:\n  compression: zstd\n", "comm.compression must be one of none, bf16"),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES))
def test_bad_config(case, tmp_path, capsys):
    text, fragment = CONFIG_CASES[case]
    path = write(tmp_path / "run.yaml", text)
    err = one_line_error(cli.main, ["run", str(path)], capsys)
    assert fragment in err
    if "topology" not in fragment:
        assert str(path) in err


def test_sfl_refuses_compressed_messages(capsys):
    err = one_line_error(cli.main, ["sfl", str(REPO / "launch" / "gaia_sfl.yaml"), "--set", "comm.compression=bf16"],
                         capsys)
    assert "comm.compression bf16 applies to dfl run's peer-to-peer messages" in err


def test_missing_config_file(tmp_path, capsys):
    err = one_line_error(cli.main, ["run", str(tmp_path / "nope.yaml")], capsys)
    assert "nope.yaml: cannot read config" in err


def test_bad_override(capsys):
    err = one_line_error(cli.main, ["run", str(REPO / "launch" / "demo.yaml"), "--set", "train.rounds"], capsys)
    assert "override 'train.rounds' must look like key.sub=value" in err


# -------------------------------------------------------------------------- topology

NODES3 = 'node [ id 0 label "a" ]\nnode [ id 1 label "b" ]\nnode [ id 2 label "c" ]\n'
TOPOLOGY_CASES = {
    "missing distance": (NODES3 + "edge [ source 0 target 1 ]\nedge [ source 1 target 2 distance 1 ]",
                         "edge a - b has no distance"),
    "negative distance": (NODES3 + "edge [ source 0 target 1 distance -5 ]\nedge [ source 1 target 2 distance 1 ]",
                          "edge a - b has distance -5"),
    "disconnected": (NODES3 + "edge [ source 0 target 1 distance 1 ]", "graph is disconnected"),
    "duplicate node": ('node [ id 0 label "a" ]\nnode [ id 1 label "a" ]\nedge [ source 0 target 1 distance 1 ]',
                       "duplicate node label 'a'"),
    "not GML": ("this is not a graph", "not a readable GML graph"),
}


@pytest.mark.parametrize("case", list(TOPOLOGY_CASES))
def test_bad_topology(case, tmp_path, capsys):
    body, fragment = TOPOLOGY_CASES[case]
    path = write(tmp_path / "net.gml", body if case == "not GML" else f"graph [\n{body}\n]\n")
    err = one_line_error(overlay_cli.main, ["--topology", str(path)], capsys)
    assert fragment in err and str(path) in err


def test_negative_compute_time(capsys):
    err = one_line_error(overlay_cli.main, ["--compute-ms", "-1"], capsys)
    assert "compute_ms[0] must be >= 0" in err


# ------------------------------------------------------------------------------ data


@pytest.fixture
def hmb(tmp_path) -> Path:
    root = tmp_path / "hmb" / "HMB_3"
    shutil.copytree(HMB, root)
    return root


def test_missing_data_folder(tmp_path, capsys):
    err = one_line_error(throughput.main, [str(tmp_path / "nowhere"), "--size", "32"], capsys)
    assert "nowhere" in err


def test_missing_label_file(hmb, capsys):
    (hmb / "sync_steering.txt").unlink()
    err = one_line_error(throughput.main, [str(hmb), "--size", "32"], capsys)
    assert "sync_steering.txt" in err


def test_row_image_mismatch(hmb, capsys):
    label = hmb / "sync_steering.txt"
    label.write_text("\n".join(label.read_text().splitlines()[:-1]) + "\n")
    err = one_line_error(throughput.main, [str(hmb), "--size", "32"], capsys)
    assert str(label) in err


def test_corrupt_jpeg(hmb, capsys):
    victim = sorted((hmb / "images").iterdir())[3]
    victim.write_bytes(victim.read_bytes()[:2000])
    err = one_line_error(throughput.main, [str(hmb), "--size", "32"], capsys)
    assert victim.name in err


def test_nan_angle(hmb, capsys):
    label = hmb / "sync_steering.txt"
    lines = label.read_text().splitlines()
    lines[2] = "nan" + lines[2][lines[2].index(","):]
    label.write_text("\n".join(lines) + "\n")
    err = one_line_error(throughput.main, [str(hmb), "--size", "32"], capsys)
    assert "sync_steering.txt" in err


def test_empty_silo_after_partition():
    from dfl.data import load_frames, partition

    frames = load_frames(HMB, fmt="dronet", size=(32, 32), cache=False)  # leave the fixture as it is
    with pytest.raises(DflError, match="1 sequences cannot fill 2 silos"):
        partition(frames, 2, method="by_sequence")
    with pytest.raises(DflError, match=r"silo \d+ gets no frames"):
        partition(frames, 40, method="iid")


def test_unknown_data_format(hmb):
    from dfl.data import load_frames

    with pytest.raises(DflError, match="unknown data format 'hdf5'"):
        load_frames(hmb, fmt="hdf5")


# ------------------------------------------------------------------------ checkpoint


@pytest.fixture
def ckpt(tmp_path) -> Path:
    path = tmp_path / "model.pt"
    save_model(path, build("dronet", (1, 32, 32)), name="dronet", input_shape=(1, 32, 32))
    return path


def test_truncated_checkpoint(ckpt, tmp_path, capsys):
    ckpt.write_bytes(ckpt.read_bytes()[:5000])
    err = one_line_error(export.main, ["--checkpoint", str(ckpt), "--format", "torchscript",
                                       "--out", str(tmp_path / "m.ts")], capsys)
    assert str(ckpt) in err and "truncated or unreadable" in err


def test_missing_checkpoint(tmp_path, capsys):
    err = one_line_error(export.main, ["--checkpoint", str(tmp_path / "gone.pt"), "--format", "onnx",
                                       "--out", str(tmp_path / "m.onnx")], capsys)
    assert "gone.pt" in err


def test_checkpoint_of_the_wrong_model(ckpt, tmp_path, capsys):
    err = one_line_error(export.main, ["--checkpoint", str(ckpt), "--format", "onnx", "--model", "fadnet",
                                       "--out", str(tmp_path / "m.onnx")], capsys)
    assert str(ckpt) in err and "fadnet" in err


def silo_checkpoint(run_dir: Path, **identity) -> dict:
    ident = {"model": "dronet", "num_parameters": 10, "topology": "gaia", "overlay": "ring", "num_silos": 11}
    ident.update(identity)
    checkpoint.save(run_dir, 0, 4, ident, {"params": torch.zeros(10)}, keep=2)
    return ident


def test_silo_checkpoint_from_another_topology(tmp_path):
    silo_checkpoint(tmp_path, topology="nws")
    here = {"model": "dronet", "num_parameters": 10, "topology": "gaia", "overlay": "ring", "num_silos": 11}
    with pytest.raises(DflError, match="is for topology 'nws', this run has 'gaia'"):
        checkpoint.load(checkpoint.path_for(tmp_path, 0, 4), here)


def test_silo_checkpoint_of_another_model(tmp_path):
    silo_checkpoint(tmp_path, model="fadnet")
    here = {"model": "dronet", "num_parameters": 10, "topology": "gaia", "overlay": "ring", "num_silos": 11}
    with pytest.raises(DflError, match="is for model 'fadnet'"):
        checkpoint.last_complete_round(tmp_path, {**here, "num_silos": 1})


def test_crafted_checkpoint_cannot_run_code(tmp_path):
    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    path = checkpoint.path_for(tmp_path, 0, 2)
    path.parent.mkdir(parents=True)
    torch.save({"model": Boom()}, path)
    with pytest.raises(DflError, match="truncated or unreadable"):
        checkpoint.load(path, {"model": "dronet"})
    assert not (tmp_path / "pwned").exists()


def test_truncated_newest_checkpoint_falls_back(tmp_path, caplog):
    ident = {"model": "dronet", "num_parameters": 10, "topology": "gaia", "overlay": "ring", "num_silos": 2}
    for rank in range(2):
        for r in (3, 7):
            checkpoint.save(tmp_path, rank, r, ident, {"params": torch.full((10,), float(r))}, keep=5)
    newest = checkpoint.path_for(tmp_path, 1, 7)
    newest.write_bytes(newest.read_bytes()[:300])
    assert checkpoint.last_complete_round(tmp_path, ident) == 3
    assert "round 7 is not complete on disk" in caplog.text


# ---------------------------------------------------------------------------- launch


def test_unknown_model_name():
    with pytest.raises(DflError, match="unknown model 'resnet50'"):
        build("resnet50", (1, 64, 64))
