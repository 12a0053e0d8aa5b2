"""Config loading: defaults, overrides, and bad input named by its dotted key."""

import subprocess
import sys

import pytest
import yaml

from dfl import config
from dfl.errors import DflError

from conftest import REPO


@pytest.mark.parametrize("name", ["demo", "gaia", "nws", "real", "gazebo", "carla", "local"])
def test_launch_configs_load(name):
    cfg = config.load_config(REPO / "launch" / f"{name}.yaml")
    assert cfg.topology.overlay == "ring" and cfg.train.rounds > 0


def test_overrides_and_roundtrip(tmp_path):
    cfg = config.load_config(REPO / "launch" / "demo.yaml",
                             ["train.rounds=7", "links.compute_ms=2.5", "eval.silos=[0, 3]", "links.mode=none"])
    assert cfg.train.rounds == 7 and cfg.links.compute_ms == 2.5 and cfg.eval.silos == [0, 3]
    path = tmp_path / "config.yaml"
    config.dump(cfg, path)
    assert config.load_config(path) == cfg
    assert yaml.safe_load(path.read_text())["train"]["rounds"] == 7


def test_int_accepted_where_float_expected():
    assert config.from_dict({"train": {"lr": 1}}).train.lr == 1.0


@pytest.mark.parametrize("data, message", [
    ({"train": {"roundz": 3}}, "unknown config key 'train.roundz'"),
    ({"bogus": {}}, "unknown config key 'bogus'"),
    ({"train": {"rounds": 0}}, "train.rounds must be > 0"),
    ({"train": {"lr": -1.0}}, "train.lr must be > 0"),
    ({"train": {"rounds": "ten"}}, "train.rounds must be an integer"),
    ({"train": {"rounds": True}}, "train.rounds must be an integer"),
    ({"links": {"core_gbps": 0}}, "links.core_gbps must be > 0"),
    ({"links": {"mode": "fast"}}, "links.mode must be one of emulate, none"),
    ({"topology": {"overlay": "hypercube"}}, "topology.overlay must be one of"),
    ({"model": {"name": "resnet"}}, "model.name must be one of fadnet, dronet"),
    ({"data": {"channels": 2}}, "data.channels must be one of 1, 3"),
    ({"eval": {"silos": []}}, "eval.silos must list at least one silo"),
    ({"train": 5}, "train must be a mapping"),
])
def test_bad_values_name_the_key(data, message):
    with pytest.raises(DflError, match=message.replace("(", r"\(").replace(")", r"\)")):
        config.from_dict(data)


def test_bad_override_syntax():
    with pytest.raises(DflError, match="must look like key.sub=value"):
        config.from_dict({}, ["train.rounds"])


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [unclosed\n")
    with pytest.raises(DflError, match="bad.yaml: not valid YAML"):
        config.load_config(bad)
    bad.write_text("train:\n  rounds: -3\n")
    with pytest.raises(DflError, match="bad.yaml: train.rounds must be > 0"):
        config.load_config(bad)


def test_dfl_run_rejects_bad_config_before_launching(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("links:\n  core_gbps: -1\n")
    proc = subprocess.run([sys.executable, "-m", "dfl.cli", "run", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"error: {bad}: links.core_gbps must be > 0, got -1.0"


def test_silo_outside_torchrun_is_a_clear_error():
    proc = subprocess.run([sys.executable, "-m", "dfl.silo", "--config", str(REPO / "launch" / "demo.yaml")],
                          capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2 and "runs under torchrun" in proc.stderr and "Traceback" not in proc.stderr


def test_installed_dfl_command_gives_one_line_errors():
    import shutil

    exe = shutil.which("dfl", path=str(REPO / ".venv" / "bin")) or shutil.which("dfl")
    if exe is None:
        pytest.skip("the dfl console script is not installed")
    proc = subprocess.run([exe, "run", str(REPO / "launch" / "demo.yaml"), "--set", "train.rounds=0"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith("train.rounds must be > 0, got 0") and "Traceback" not in proc.stderr
