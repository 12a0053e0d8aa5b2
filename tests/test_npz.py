"""FADNet archives that carry the frames (``imgs`` + ``ground_truths``), as the authors release them."""

from __future__ import annotations

import json
import logging
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from dfl import config
from dfl.data import load_frames
from dfl.data.preprocess import crop_to_input
from dfl.errors import DflError
from dfl.silodata import capped_test, silo_frames

from conftest import REPO, SQUARE, errors, torchrun

HMB_EXP = Path(__file__).parent / "data" / "udacity_hmb3" / "HMB_3_sample"


def hmb_crops(size: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The 32 real HMB_3 frames cropped to ``size`` squares the way FADNet's release stores them, with angles."""
    images = sorted((HMB_EXP / "images").iterdir())
    crops = np.stack([crop_to_input(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), (size, size))[0] for p in images])
    angles = np.loadtxt(HMB_EXP / "sync_steering.txt", delimiter=",", comments="#", usecols=0, ndmin=1)
    return crops, angles[: len(crops)]


CROPS, ANGLES = hmb_crops()


LAYOUTS = {
    "NHW": lambda a: a,
    "N1HW": lambda a: a[:, np.newaxis],
    "NHW1": lambda a: a[..., np.newaxis],
}
SCALES = {
    "uint8": lambda a: a,
    "float32 in 0-255": lambda a: a.astype(np.float32),
    "float64 in 0-1": lambda a: a / 255.0,
}


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("scale", SCALES)
@pytest.mark.parametrize("compressed", [False, True])
def test_every_accepted_form_gives_the_same_frames(tmp_path, caplog, layout, scale, compressed):
    save = np.savez_compressed if compressed else np.savez
    save(tmp_path / "silo.npz", imgs=SCALES[scale](LAYOUTS[layout](CROPS)), ground_truths=ANGLES)
    with caplog.at_level(logging.INFO, logger="dfl.data"):
        frames = load_frames(tmp_path / "silo.npz", fmt="npz", size=200, cache=False)
    np.testing.assert_array_equal(frames.images[:, 0], CROPS)  # 200x200 crops are taken as they are
    np.testing.assert_allclose(frames.angles, ANGLES, rtol=1e-6)
    assert frames.group_names == ("silo",)
    assert f"imgs {LAYOUTS[layout](CROPS).shape} {scale}" in caplog.text  # says what it found


def test_archived_crops_match_the_image_files(tmp_path):
    """The same real frames read from the JPEGs and from an archive of 200x200 crops agree."""
    from_files = load_frames(HMB_EXP, fmt="dronet", size=200, cache=False)
    np.testing.assert_array_equal(from_files.images[:, 0], CROPS)
    # At 64x64 the crops are only resized; the file path resizes the whole frame first, then crops the
    # same field of view, so the two differ by interpolation only.
    small_files = load_frames(HMB_EXP, fmt="dronet", size=64, cache=False).images.astype(np.float64)
    archive = tmp_path / "hmb.npz"
    np.savez(archive, imgs=CROPS, ground_truths=ANGLES)
    small_archive = load_frames(archive, fmt="npz", size=64, cache=False).images.astype(np.float64)
    np.testing.assert_array_equal(small_archive[:, 0], [cv2.resize(c, (64, 64), interpolation=cv2.INTER_AREA)
                                                        for c in CROPS])
    assert np.abs(small_archive - small_files).mean() < 3.0


def test_non_square_frames_get_the_full_crop(tmp_path):
    full = np.stack([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((HMB_EXP / "images").iterdir())])
    np.savez(tmp_path / "full.npz", imgs=full, ground_truths=ANGLES)
    frames = load_frames(tmp_path / "full.npz", fmt="npz", size=64, cache=False)
    np.testing.assert_array_equal(frames.images, load_frames(HMB_EXP, fmt="dronet", size=64, cache=False).images)


def write_release(root: Path, silos: list[tuple[np.ndarray, np.ndarray]], test: tuple[np.ndarray, np.ndarray]):
    """FADNet's release layout: train/<rank>.npz, the pooled train/train.npz and test/test.npz."""
    (root / "train").mkdir(parents=True)
    (root / "test").mkdir()
    for rank, (imgs, angles) in enumerate(silos):
        np.savez(root / "train" / f"{rank}.npz", imgs=imgs, ground_truths=angles)
    np.savez(root / "train" / "train.npz", imgs=np.concatenate([s[0] for s in silos]),
             ground_truths=np.concatenate([s[1] for s in silos]))
    np.savez(root / "test" / "test.npz", imgs=test[0].astype(np.float32) / 255.0, ground_truths=test[1])


def test_release_folder_maps_archive_i_to_silo_i(tmp_path, caplog):
    # 11 archives, so 10.npz must come after 9.npz (numeric, not name order)
    silos = [(CROPS[i : i + 3], ANGLES[i : i + 3] + i) for i in range(11)]
    write_release(tmp_path / "gaia", silos, (CROPS[-4:], ANGLES[-4:]))
    cfg = config.load_config(REPO / "launch" / "gazebo.yaml",
                             [f"data.root={tmp_path / 'gaia'}", "data.input_size=32"])
    with caplog.at_level(logging.INFO, logger="dfl.data"):
        own, train, parts = silo_frames(cfg, 10, 11)
    assert "skipping train.npz (pooled copies)" in caplog.text
    assert train.group_names == tuple(str(i) for i in range(11)) and len(train) == 33
    for rank, part in enumerate(parts):
        np.testing.assert_allclose(train.angles[part], silos[rank][1], rtol=1e-6)
    np.testing.assert_allclose(own.angles, silos[10][1], rtol=1e-6)
    np.testing.assert_allclose(capped_test(cfg).angles, ANGLES[-4:], rtol=1e-6)


def test_streaming_never_holds_the_whole_array(tmp_path):
    """A 64 MB float archive is read a few MB at a time; the frames kept are only the small output."""
    n = 400
    rows, cols = np.mgrid[0:200, 0:200]
    imgs = np.stack([(rows + cols + 3 * i) % 256 for i in range(n)]).astype(np.float32)
    np.savez_compressed(tmp_path / "big.npz", imgs=imgs, ground_truths=np.linspace(-0.5, 0.5, n))
    del imgs
    tracemalloc.start()
    try:
        frames = load_frames(tmp_path / "big.npz", fmt="npz", size=32, cache=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert frames.images.shape == (n, 1, 32, 32)
    assert peak < 20e6, f"peak {peak / 1e6:.1f} MB for a {n * 200 * 200 * 4 / 1e6:.0f} MB array"


def test_cached_archive_is_mapped_and_follows_edits(tmp_path):
    np.savez(tmp_path / "a.npz", imgs=CROPS, ground_truths=ANGLES)
    first = load_frames(tmp_path / "a.npz", fmt="npz", size=32)
    again = load_frames(tmp_path / "a.npz", fmt="npz", size=32)
    assert isinstance(again.images, np.memmap) or isinstance(again.images.base, np.memmap)
    np.testing.assert_array_equal(first.images, again.images)
    np.savez(tmp_path / "a.npz", imgs=255 - CROPS, ground_truths=ANGLES)  # edited: a new cache key
    np.testing.assert_array_equal(load_frames(tmp_path / "a.npz", fmt="npz", size=32).images,
                                  load_frames(tmp_path / "a.npz", fmt="npz", size=32, cache=False).images)
    assert not np.array_equal(first.images, load_frames(tmp_path / "a.npz", fmt="npz", size=32).images)


def test_non_finite_angle_is_named_or_skipped(tmp_path):
    angles = ANGLES.copy()
    angles[5] = np.nan
    np.savez(tmp_path / "s.npz", imgs=CROPS, ground_truths=angles)
    with pytest.raises(DflError, match=r"s\.npz: ground_truths\[5\] = nan is not finite"):
        load_frames(tmp_path / "s.npz", fmt="npz", size=32, cache=False)
    frames = load_frames(tmp_path / "s.npz", fmt="npz", size=32, cache=False, skip_corrupt=True)
    assert len(frames) == 31 and np.isfinite(frames.angles).all()
    # the frame after the dropped one moves up, with its own label
    np.testing.assert_array_equal(frames.images[5, 0], cv2.resize(CROPS[6], (32, 32), interpolation=cv2.INTER_AREA))
    assert frames.angles[5] == pytest.approx(ANGLES[6])


def _truncated(path: Path) -> None:
    np.savez(path, imgs=CROPS, ground_truths=ANGLES)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


BAD = {
    "no ground_truths": (lambda p: np.savez(p, imgs=CROPS), r"no ground_truths array"),
    "no frames": (lambda p: np.savez(p, ground_truths=ANGLES), r"neither file_names nor imgs"),
    "both forms": (lambda p: np.savez(p, imgs=CROPS, file_names=np.array(["a.jpg"] * 32), ground_truths=ANGLES),
                   r"both file_names and imgs"),
    "unequal lengths": (lambda p: np.savez(p, imgs=CROPS, ground_truths=ANGLES[:-1]),
                        r"32 imgs but 31 ground_truths"),
    "rank 2": (lambda p: np.savez(p, imgs=CROPS[:, 0], ground_truths=ANGLES), r"imgs has shape \(32, 200\)"),
    "rank 5": (lambda p: np.savez(p, imgs=CROPS[:, None, :, :, None], ground_truths=ANGLES), r"imgs has shape"),
    "colour": (lambda p: np.savez(p, imgs=np.repeat(CROPS[..., None], 3, axis=3), ground_truths=ANGLES),
               r"expected grayscale"),
    "object frames": (lambda p: np.savez(p, imgs=np.array([CROPS[0], None], dtype=object), ground_truths=ANGLES[:2]),
                      r"cannot read archive|dtype object"),
    "object angles": (lambda p: np.savez(p, imgs=CROPS[:2], ground_truths=np.array([0.1, None], dtype=object)),
                      r"cannot read archive"),
    "text angles": (lambda p: np.savez(p, imgs=CROPS[:2], ground_truths=np.array(["0.1", "0.2"])),
                    r"ground_truths has dtype <U3"),
    "angles 2-D": (lambda p: np.savez(p, imgs=CROPS[:2], ground_truths=np.zeros((2, 2))),
                   r"ground_truths has shape \(2, 2\)"),
    "pixels above 255": (lambda p: np.savez(p, imgs=CROPS.astype(np.float32) * 2, ground_truths=ANGLES),
                         r"imgs values span 2\.\.510; expected 0-255 or 0-1"),
    "negative pixels": (lambda p: np.savez(p, imgs=CROPS.astype(np.int16) - 128, ground_truths=ANGLES),
                        r"imgs values span -127\.\.127"),
    "nan pixels": (lambda p: np.savez(p, imgs=np.where(np.arange(32)[:, None, None] == 7, np.nan, CROPS / 255.0),
                                      ground_truths=ANGLES), r"imgs\[7\] has non-finite pixel values"),
    "boolean frames": (lambda p: np.savez(p, imgs=CROPS > 128, ground_truths=ANGLES), r"imgs has dtype bool"),
    "truncated": (_truncated, r"cannot read archive|damaged|truncated"),
}


@pytest.mark.parametrize("case", BAD)
def test_malformed_archive_is_one_line_naming_archive_and_key(tmp_path, case):
    make, message = BAD[case]
    make(tmp_path / "silo.npz")
    with pytest.raises(DflError, match=message) as err:
        load_frames(tmp_path / "silo.npz", fmt="npz", size=32, cache=False)
    text = str(err.value)
    assert text.startswith(f"{tmp_path / 'silo.npz'}: ") and "\n" not in text


def test_unknown_archive_beside_numbered_ones_is_a_warning(tmp_path, caplog):
    for name in ("0", "1", "extra"):
        np.savez(tmp_path / f"{name}.npz", imgs=CROPS[:2], ground_truths=ANGLES[:2])
    np.savez(tmp_path / ".hidden.npz", x=np.zeros(1))  # never an archive
    with caplog.at_level(logging.WARNING, logger="dfl.data"):
        frames = load_frames(tmp_path, fmt="npz", size=32, cache=False)
    assert frames.group_names == ("0", "1")
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING] == [
        f"{tmp_path}: reading the 2 numbered per-silo archives; skipping extra.npz (pooled copies)"]


def test_grayscale_archive_refuses_rgb_and_mixed_folders(tmp_path):
    np.savez(tmp_path / "0.npz", imgs=CROPS, ground_truths=ANGLES)
    with pytest.raises(DflError, match=r"0\.npz: imgs holds grayscale frames; set data.channels: 1"):
        load_frames(tmp_path / "0.npz", fmt="npz", size=32, channels=3, cache=False)
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), CROPS[0])
    np.savez(tmp_path / "1.npz", file_names=np.array(["images/a.png"]), ground_truths=np.array([0.1]))
    with pytest.raises(DflError, match=r"1\.npz: mixes imgs and file_names archives"):
        load_frames(tmp_path, fmt="npz", size=32, cache=False)


def test_authors_layout_trains_a_federation(tmp_path):
    """Four silos on the square topology train from a release-style tree with torchrun."""
    silos = [(CROPS[8 * i : 8 * i + 8], ANGLES[8 * i : 8 * i + 8]) for i in range(4)]
    write_release(tmp_path / "square", silos, (CROPS, ANGLES))
    run_dir = tmp_path / "run"
    proc = torchrun(4, "--config", str(REPO / "launch" / "gazebo.yaml"),
                    *[x for kv in (f"topology.name={SQUARE}", f"data.root={tmp_path / 'square'}",
                                   "data.input_size=32", "train.rounds=4", "train.batch_size=4", "eval.every=2",
                                   "model.name=dronet", f"output.dir={run_dir}", "checkpoint.every=0")
                      for x in ("--set", kv)])
    assert proc.returncode == 0, errors(proc)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["round"] == 3 and np.isfinite(summary["rmse"])
    assert summary["constant_rmse"] == pytest.approx(float(np.sqrt(np.mean((ANGLES - ANGLES.mean()) ** 2))), rel=1e-4)
