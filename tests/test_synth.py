"""The synthetic driving world: layout, determinism, caching, domain shift, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dfl.data import load_frames
from dfl.data import synth, world
from dfl.errors import DflError

TINY = {"silos": 3, "frames": 8, "size": 32, "seed": 0, "test_frames": 6}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "tiny"
    assert synth.generate(out, **TINY)
    return out


def all_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_is_dronet_with_4_3_frames(tiny: Path) -> None:
    assert sorted(p.name for p in (tiny / "training").iterdir()) == ["silo_00", "silo_01", "silo_02"]
    assert [p.name for p in (tiny / "testing").iterdir()] == ["test"]
    images = sorted((tiny / "training" / "silo_01" / "images").iterdir())
    assert len(images) == 8
    meta = json.loads((tiny / "synth.json").read_text())
    assert meta["frame_size_wh"] == [51, 38]  # round(1.6 * 32) x round(1.2 * 32)
    assert [s["name"] for s in meta["silos"]] == ["silo_00", "silo_01", "silo_02"]
    assert {s["lighting"] for s in meta["silos"]} == {"noon", "night", "dawn"}
    assert not list(tiny.parent.glob(".tiny.partial-*"))

    train = load_frames(tiny / "training", size=32, cache=False)
    test = load_frames(tiny / "testing", size=32, cache=False)
    assert train.images.shape == (24, 1, 32, 32)
    assert train.group_names == ("silo_00", "silo_01", "silo_02")
    np.testing.assert_array_equal(np.bincount(train.groups), [8, 8, 8])
    assert len(test) == 6
    assert np.all(np.abs(train.angles) <= world.MAX_ANGLE)


def test_same_seed_gives_identical_bytes(tiny: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    synth.generate(again, **TINY)
    assert all_bytes(again) == all_bytes(tiny)
    parallel = tmp_path / "parallel"
    synth.generate(parallel, **TINY, workers=2)
    assert all_bytes(parallel) == all_bytes(tiny)
    other = tmp_path / "other"
    synth.generate(other, **{**TINY, "seed": 1})
    assert all_bytes(other) != all_bytes(tiny)


def test_existing_set_is_reused_and_a_different_one_refused(tiny: Path) -> None:
    before = all_bytes(tiny)
    assert synth.generate(tiny, **TINY) is False
    assert all_bytes(tiny) == before
    with pytest.raises(DflError, match="frames"):
        synth.generate(tiny, **{**TINY, "frames": 9})


def test_failed_generation_leaves_nothing_behind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"n": 0}
    real_render = world.render

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 10:
            raise RuntimeError("disk on fire")
        return real_render(*args, **kwargs)

    monkeypatch.setattr(world, "render", flaky)
    with pytest.raises(RuntimeError):
        synth.generate(tmp_path / "half", **TINY)
    assert list(tmp_path.iterdir()) == []


def test_domain_shift_between_night_and_noon_silos(tiny: Path) -> None:
    meta = json.loads((tiny / "synth.json").read_text())
    lighting = [s["lighting"] for s in meta["silos"]]
    frames = load_frames(tiny / "training", size=32, cache=False)
    mean = {name: frames.images[frames.groups == i].mean() for i, name in enumerate(lighting)}
    assert mean["noon"] > 2.0 * mean["night"]
    assert mean["noon"] > mean["dawn"] > mean["night"]


def test_silos_favour_different_curves() -> None:
    worlds = synth.make_worlds(11, seed=0)
    biases = sorted(w.steering_bias for w in worlds)
    assert biases[0] == pytest.approx(-synth.MAX_BIAS) and biases[-1] == pytest.approx(synth.MAX_BIAS)
    drives = [[world.steering_angle(f.curve, f.offset, w) for f in synth._silo_drive(w, i, 200, 0)]
              for i, w in enumerate(worlds)]
    means = np.array([np.mean(d) for d in drives])
    assert means.max() - means.min() > 0.15
    all_angles = np.concatenate(drives)
    assert np.abs(all_angles).max() <= 0.5 and 0.1 < all_angles.std() < 0.3


def test_curve_direction_moves_the_far_road(tmp_path: Path) -> None:
    # Positive curve = left: the lane markings near the horizon shift left.
    w = world.make_world(("noon", "clear"), 0.0, np.random.default_rng(0))
    rows = []
    for curve in (-1.0, 1.0):
        image = world.render(w, curve, 0.0, 0.0, np.random.default_rng(1), 160, 120).mean(axis=2)
        band = image[55:65]  # a few rows below the horizon
        bright = band > np.percentile(band, 97)
        rows.append(np.nonzero(bright)[1].mean())
    assert rows[1] < rows[0]


def test_cli_writes_then_reports_cached(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    args = [sys.executable, "-m", "dfl.data.synth", "--out", str(out), "--silos", "2", "--frames", "3", "--size", "32"]
    first = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    assert "wrote 2 silos" in first.stdout
    assert (out / "training" / "silo_01" / "sync_steering.txt").is_file()
    second = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0 and "cached" in second.stdout


@pytest.mark.parametrize("bad", [["--silos", "0"], ["--frames", "many"], ["--no-such-flag"]])
def test_cli_bad_argument_exits_2_with_one_line(tmp_path: Path, bad: list[str]) -> None:
    args = [sys.executable, "-m", "dfl.data.synth", "--out", str(tmp_path / "x"), *bad]
    result = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not (tmp_path / "x").exists()
