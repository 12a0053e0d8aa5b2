"""Checkpoint convention (save_model/load_model) and the ONNX/TorchScript exporter."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dfl import export
from dfl.errors import DflError
from dfl.models import MODELS, build, count_parameters, load_model, save_model

# TorchScript is deprecated upstream but is one of the formats we ship.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.*` is deprecated:DeprecationWarning")

SHAPE = (1, 64, 64)


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def _trained_looking(name: str, shape: tuple[int, int, int] = SHAPE) -> torch.nn.Module:
    """A model whose BN running stats are no longer the defaults, so a lost buffer shows."""
    model = build(name, shape)
    with torch.no_grad():
        model(torch.rand(4, *shape) * 3.0)
    return model.eval()


def _save(tmp_path: Path, name: str = "fadnet", **extra: object) -> tuple[Path, torch.nn.Module]:
    model = _trained_looking(name)
    path = tmp_path / f"{name}.pt"
    save_model(path, model, name=name, input_shape=SHAPE, extra=extra or None)
    return path, model


def test_roundtrip_restores_weights_meta_and_outputs(tmp_path: Path) -> None:
    path, model = _save(tmp_path, "fadnet", round=7, silo="gaia-3")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fadnet.pt"]  # no temp file left

    loaded, meta = load_model(path)
    assert meta == {
        "model": "fadnet",
        "norm": "batch",
        "input_shape": [1, 64, 64],
        "num_parameters": 309_030,
        "round": 7,
        "silo": "gaia-3",
    }
    assert not loaded.training
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(a, b), k
    x = torch.rand(2, *SHAPE)
    with torch.no_grad():
        assert torch.equal(loaded(x), model(x))


def test_checkpoint_file_layout(tmp_path: Path) -> None:
    path, model = _save(tmp_path, "dronet")
    data = torch.load(path, weights_only=True)
    assert set(data) == {"model", "norm", "input_shape", "num_parameters", "state_dict"}
    assert data["num_parameters"] == count_parameters(model) == 308_897


def test_save_overwrites_atomically(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "dronet")
    save_model(path, build("dronet", SHAPE), name="dronet", input_shape=SHAPE, extra={"round": 2})
    assert load_model(path)[1]["round"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["dronet.pt"]


def test_extra_may_not_shadow_reserved_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="state_dict"):
        save_model(tmp_path / "m.pt", build("dronet", SHAPE), name="dronet", input_shape=SHAPE,
                   extra={"state_dict": {}})
    assert list(tmp_path.iterdir()) == []


def test_missing_checkpoint_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.pt"
    with pytest.raises(DflError, match=f"checkpoint {path} does not exist"):
        load_model(path)


def test_truncated_checkpoint_names_the_file(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "dronet")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DflError, match=f"checkpoint {path} is truncated or unreadable"):
        load_model(path)


def test_checkpoint_of_the_other_model_is_refused(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "dronet")
    data = torch.load(path, weights_only=True)
    data["model"] = "fadnet"
    torch.save(data, path)
    with pytest.raises(DflError, match=rf"checkpoint {path} stores 308897 parameters but fadnet .* has 309030"):
        load_model(path)


def test_wrong_parameter_count_is_refused(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "fadnet")
    data = torch.load(path, weights_only=True)
    data["num_parameters"] += 1
    torch.save(data, path)
    with pytest.raises(DflError, match=f"checkpoint {path} stores 309031 parameters"):
        load_model(path)


def test_weights_that_do_not_fit_are_refused(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "dronet")
    data = torch.load(path, weights_only=True)
    data["state_dict"]["head.weight"] = torch.zeros(1, 7)
    torch.save(data, path)
    with pytest.raises(DflError, match=f"checkpoint {path} does not fit dronet"):
        load_model(path)


def test_non_checkpoint_dict_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"weights": [1, 2]}, path)
    with pytest.raises(DflError, match="not a dfl model checkpoint"):
        load_model(path)


@pytest.mark.parametrize("name", MODELS)
def test_onnx_export_matches_pytorch(tmp_path: Path, name: str) -> None:
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")  # the torch.export-based ONNX exporter needs it
    path, model = _save(tmp_path, name)
    out = tmp_path / f"{name}.onnx"
    assert export.main(["--checkpoint", str(path), "--format", "onnx", "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, out.name])  # weights embedded

    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    for batch in (1, 3):  # the batch dimension is dynamic
        x = torch.rand(batch, *SHAPE)
        (got,) = session.run(None, {export.ONNX_INPUT: x.numpy()})
        with torch.no_grad():
            expected = model(x).numpy()
        assert got.shape == (batch, 1)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)


def test_torchscript_export_matches_pytorch(tmp_path: Path) -> None:
    model = _trained_looking("fadnet")
    model.train()  # the export must still be the eval-mode network
    out = tmp_path / "fadnet.ts"
    export.export_model(model, SHAPE, "torchscript", out)
    assert model.training
    loaded = torch.jit.load(str(out))
    x = torch.rand(2, *SHAPE)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), model.eval()(x), rtol=1e-5, atol=1e-6)


def test_bare_state_dict_needs_model_and_shape(tmp_path: Path) -> None:
    model = _trained_looking("dronet")
    path = tmp_path / "weights.pt"
    torch.save(model.state_dict(), path)
    out = tmp_path / "dronet.ts"
    with pytest.raises(DflError, match="bare state_dict; pass --model and --input-shape"):
        export.main(["--checkpoint", str(path), "--format", "torchscript", "--out", str(out)])
    argv = ["--checkpoint", str(path), "--format", "torchscript", "--out", str(out),
            "--model", "dronet", "--input-shape", "1,64,64"]
    assert export.main(argv) == 0
    x = torch.rand(2, *SHAPE)
    with torch.no_grad():
        torch.testing.assert_close(torch.jit.load(str(out))(x), model(x))


def test_flags_must_agree_with_the_checkpoint(tmp_path: Path) -> None:
    path, _ = _save(tmp_path, "fadnet")
    out = tmp_path / "x.ts"
    base = ["--checkpoint", str(path), "--format", "torchscript", "--out", str(out)]
    with pytest.raises(DflError, match="holds 'fadnet', not --model 'dronet'"):
        export.main([*base, "--model", "dronet"])
    with pytest.raises(DflError, match=r"input shape \[1, 64, 64\], not --input-shape \[1, 200, 200\]"):
        export.main([*base, "--input-shape", "1,200,200"])
    assert not out.exists()


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dfl.export", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_writes_a_torchscript_file(tmp_path: Path) -> None:
    path, model = _save(tmp_path, "dronet")
    out = tmp_path / "deploy" / "dronet.ts"
    result = _run_cli("--checkpoint", str(path), "--format", "torchscript", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"wrote {out} (torchscript, dronet, input 1,64,64)"
    x = torch.rand(1, *SHAPE)
    with torch.no_grad():
        torch.testing.assert_close(torch.jit.load(str(out))(x), model(x))


def test_cli_missing_checkpoint_exits_2_with_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.pt"
    result = _run_cli("--checkpoint", str(missing), "--format", "onnx", "--out", str(tmp_path / "x.onnx"))
    assert result.returncode == 2
    assert result.stderr.splitlines() == [f"error: checkpoint {missing} does not exist"]
    assert result.stdout == ""
    assert not (tmp_path / "x.onnx").exists()
