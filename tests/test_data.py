"""Readers, preprocessing, cache and batch transforms on the real fixtures in tests/data."""

from __future__ import annotations

import logging
import math
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dfl.data import Frames, augment, load_frames, to_float
from dfl.data import cache as frame_cache
from dfl.data.preprocess import crop_to_input, resize_shape
from dfl.errors import DflError

DATA = Path(__file__).parent / "data"
HMB = DATA / "udacity_hmb3"
HMB_EXP = HMB / "HMB_3_sample"
SIM = DATA / "udacity_sim"
SIM_WIN = DATA / "udacity_sim_winpaths"
NPZ = DATA / "fadnet_npz"
DEG25 = math.radians(25.0)


@pytest.fixture
def hmb_copy(tmp_path: Path) -> Path:
    """A writable copy of the HMB_3 experiment, for tests that damage or cache it."""
    dst = tmp_path / "root" / "HMB_3_sample"
    shutil.copytree(HMB_EXP, dst)
    return dst


def sorted_images(folder: Path) -> list[Path]:
    return sorted((folder / "images").iterdir())


# ---- DroNet layout -------------------------------------------------------------------------


def test_dronet_reads_real_hmb3_sample_with_first_row_angle() -> None:
    frames = load_frames(HMB, cache=False)
    assert isinstance(frames, Frames)
    assert len(frames) == 32
    assert frames.images.shape == (32, 1, 200, 200) and frames.images.dtype == np.uint8
    assert frames.angles.dtype == np.float32 and frames.groups.dtype == np.int64
    # First and fourth data rows of sync_steering.txt, in radians as stored.
    assert frames.angles[0] == pytest.approx(-0.0169280299332)
    assert frames.angles[3] == pytest.approx(-0.386822964619)
    assert frames.group_names == ("HMB_3_sample",)
    assert np.all(frames.groups == 0)
    assert frames.angles.min() == pytest.approx(-0.878, abs=1e-3)
    assert frames.angles.max() == pytest.approx(0.950, abs=1e-3)


def test_experiment_folder_as_root_equals_parent_root() -> None:
    direct = load_frames(HMB_EXP, cache=False)
    parent = load_frames(HMB, cache=False)
    np.testing.assert_array_equal(direct.images, parent.images)
    np.testing.assert_array_equal(direct.angles, parent.angles)


def test_channels_and_size_give_model_input_shape() -> None:
    rgb = load_frames(HMB_EXP, cache=False, size=64, channels=3)
    assert rgb.images.shape == (32, 3, 64, 64)
    wide = load_frames(HMB_EXP, cache=False, size=(48, 96))
    assert wide.images.shape == (32, 1, 48, 96)


def test_images_sort_by_first_integer_not_lexicographically(tmp_path: Path) -> None:
    exp = tmp_path / "exp"
    (exp / "images").mkdir(parents=True)
    numbers = [1, 2, 10]  # lexicographic order would be 1, 10, 2
    for n in numbers:
        cv2.imwrite(str(exp / "images" / f"img_{n}_cam7.png"), np.full((48, 64), n * 20, np.uint8))
    (exp / "sync_steering.txt").write_text("# angle\n0.01,0\n0.02,0\n0.10,0\n")
    frames = load_frames(exp, cache=False, size=32)
    brightness = frames.images.reshape(3, -1).mean(axis=1)
    np.testing.assert_allclose(brightness, [20, 40, 200], atol=1)
    np.testing.assert_allclose(frames.angles, [0.01, 0.02, 0.10], rtol=1e-6)


def test_count_mismatch_names_the_label_file(hmb_copy: Path) -> None:
    sorted_images(hmb_copy)[5].unlink()
    with pytest.raises(DflError, match=r"sync_steering\.txt: 32 steering rows but 31 images"):
        load_frames(hmb_copy, cache=False)


def test_missing_images_folder_or_label_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "root" / "exp_a" / "images").mkdir(parents=True)
    with pytest.raises(DflError, match="exp_a.*sync_steering.txt"):
        load_frames(tmp_path / "root", cache=False)
    (tmp_path / "root2" / "exp_b").mkdir(parents=True)
    with pytest.raises(DflError, match="exp_b.*images/"):
        load_frames(tmp_path / "root2", cache=False)


def test_truncated_jpeg_is_refused_naming_the_file(hmb_copy: Path) -> None:
    victim = sorted_images(hmb_copy)[7]
    victim.write_bytes(victim.read_bytes()[:20000])
    with pytest.raises(DflError, match=f"{victim.name}.*truncated"):
        load_frames(hmb_copy, cache=False)


def test_undecodable_image_is_refused_naming_the_file(hmb_copy: Path) -> None:
    victim = sorted_images(hmb_copy)[2]
    victim.write_bytes(b"this is not a jpeg at all")
    with pytest.raises(DflError, match=victim.name):
        load_frames(hmb_copy, cache=False)


def test_non_finite_angle_is_refused_naming_file_and_line(hmb_copy: Path) -> None:
    label = hmb_copy / "sync_steering.txt"
    lines = label.read_text().splitlines()
    lines[4] = "nan,0,0,0,0,0"
    label.write_text("\n".join(lines) + "\n")
    with pytest.raises(DflError, match=r"sync_steering\.txt:5.*not finite"):
        load_frames(hmb_copy, cache=False)


def test_skip_corrupt_drops_and_logs_the_count(hmb_copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    images = sorted_images(hmb_copy)
    images[1].write_bytes(images[1].read_bytes()[:5000])
    images[9].write_bytes(b"garbage")
    label = hmb_copy / "sync_steering.txt"
    lines = label.read_text().splitlines()
    lines[1 + 20] = "inf,0,0,0,0,0"
    label.write_text("\n".join(lines) + "\n")
    clean = load_frames(HMB_EXP, cache=False)
    with caplog.at_level(logging.WARNING, logger="dfl.data"):
        frames = load_frames(hmb_copy, cache=False, skip_corrupt=True)
    assert len(frames) == 29
    keep = [i for i in range(32) if i not in (1, 9, 20)]
    np.testing.assert_array_equal(frames.images, clean.images[keep])
    np.testing.assert_array_equal(frames.angles, clean.angles[keep])
    assert "skipped 3 corrupt frames" in caplog.text


# ---- cache ---------------------------------------------------------------------------------


def test_cache_roundtrip_equals_uncached(hmb_copy: Path) -> None:
    uncached = load_frames(hmb_copy, cache=False)
    assert not (hmb_copy / frame_cache.CACHE_DIR).exists()
    first = load_frames(hmb_copy)
    entries = list((hmb_copy / frame_cache.CACHE_DIR).glob("*.npy"))
    assert len(entries) == 1
    second = load_frames(hmb_copy)
    for frames in (first, second):
        np.testing.assert_array_equal(frames.images, uncached.images)
        np.testing.assert_array_equal(frames.angles, uncached.angles)
    # The second load really came from the cache: poison the entry and see it.
    poisoned = np.load(entries[0])
    poisoned[0] = 7
    np.save(entries[0], poisoned)
    assert np.all(load_frames(hmb_copy).images[0] == 7)


def test_changed_image_or_size_misses_the_cache(hmb_copy: Path) -> None:
    load_frames(hmb_copy, size=64)
    image = sorted_images(hmb_copy)[0]
    stat = image.stat()
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    load_frames(hmb_copy, size=64)
    load_frames(hmb_copy, size=32)
    assert len(list((hmb_copy / frame_cache.CACHE_DIR).glob("*.npy"))) == 3


def test_cached_skip_corrupt_entry_does_not_hide_errors(hmb_copy: Path) -> None:
    victim = sorted_images(hmb_copy)[3]
    victim.write_bytes(victim.read_bytes()[:3000])
    assert len(load_frames(hmb_copy, skip_corrupt=True)) == 31
    assert len(load_frames(hmb_copy, skip_corrupt=True)) == 31
    with pytest.raises(DflError, match=victim.name):
        load_frames(hmb_copy)


def test_unwritable_cache_falls_back_silently(hmb_copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    # A file where the cache folder should be makes every write fail, even for root.
    (hmb_copy / frame_cache.CACHE_DIR).write_text("in the way")
    with caplog.at_level(logging.DEBUG, logger="dfl.data"):
        frames = load_frames(hmb_copy)
    np.testing.assert_array_equal(frames.images, load_frames(HMB_EXP, cache=False).images)
    assert not [r for r in caplog.records if r.levelno > logging.DEBUG]
    assert "not caching" in caplog.text


# ---- FADNet npz ----------------------------------------------------------------------------


def test_npz_folder_gives_one_group_per_archive() -> None:
    frames = load_frames(NPZ, fmt="npz", size=64, cache=False)
    assert frames.group_names == ("silo_a", "silo_b")
    np.testing.assert_array_equal(frames.groups, [0, 0, 0, 0, 1, 1])
    np.testing.assert_allclose(frames.angles, [0.1, -0.25, 0.0, 0.42, -0.05, 0.3], rtol=1e-6)
    assert frames.images.shape == (6, 1, 64, 64)


def test_npz_single_archive_path() -> None:
    frames = load_frames(NPZ / "silo_b.npz", fmt="npz", size=64, cache=False)
    assert frames.group_names == ("silo_b",)
    np.testing.assert_allclose(frames.angles, [-0.05, 0.3], rtol=1e-6)
    full = load_frames(NPZ, fmt="npz", size=64, cache=False)
    np.testing.assert_array_equal(frames.images, full.images[4:])


def test_npz_missing_key_or_image_is_named(tmp_path: Path) -> None:
    np.savez(tmp_path / "bad.npz", file_names=np.array(["images/x.jpg"]))
    with pytest.raises(DflError, match="bad.npz.*ground_truths"):
        load_frames(tmp_path / "bad.npz", fmt="npz", cache=False)
    np.savez(tmp_path / "gone.npz", file_names=np.array(["images/x.jpg"]), ground_truths=np.array([0.1]))
    with pytest.raises(DflError, match=r"gone.npz.*images/x\.jpg"):
        load_frames(tmp_path / "gone.npz", fmt="npz", cache=False)


# ---- Udacity simulator ---------------------------------------------------------------------


def test_sim_driving_log_converts_steering_to_radians() -> None:
    frames = load_frames(SIM, fmt="sim", size=64, cache=False)
    assert len(frames) == 40 and frames.group_names == ("udacity_sim",)
    labels = [float(line.split(",")[1]) for line in (SIM / "labels.csv").read_text().splitlines()[1:]]
    np.testing.assert_allclose(frames.angles, np.array(labels) * DEG25, rtol=1e-6, atol=1e-7)
    assert frames.angles.max() == pytest.approx(DEG25)  # a full-lock 1.0 row


def test_sim_labels_csv_matches_driving_log() -> None:
    log = load_frames(SIM / "driving_log.csv", fmt="sim", size=64, cache=False)
    labels = load_frames(SIM / "labels.csv", fmt="sim", size=64, cache=False)
    np.testing.assert_array_equal(log.images, labels.images)
    np.testing.assert_array_equal(log.angles, labels.angles)


def test_sim_steering_point_two_is_five_degrees(tmp_path: Path) -> None:
    image = sorted((SIM / "images").iterdir())[0]
    shutil.copy2(image, tmp_path / image.name)
    (tmp_path / "driving_log.csv").write_text(f"{image.name}, left.jpg, right.jpg, 0.2, 0.5, 0, 20.1\n")
    frames = load_frames(tmp_path, fmt="sim", size=32, cache=False)
    assert frames.angles[0] == pytest.approx(0.2 * DEG25)
    assert frames.angles[0] == pytest.approx(0.0872665, abs=1e-6)


def test_sim_windows_absolute_paths_resolve_in_img_folder() -> None:
    frames = load_frames(SIM_WIN, fmt="sim", size=64, cache=False)
    assert len(frames) == 8
    expected = [0.0, -0.2211132, 0.4232334, -0.3701625, 0.0, -0.1891494, 1.0, 1.0]
    np.testing.assert_allclose(frames.angles, np.array(expected) * DEG25, rtol=1e-6)
    by_name = load_frames(SIM, fmt="sim", size=64, cache=False)
    # The same frames as in the relative-path fixture (every fifth of its rows).
    np.testing.assert_array_equal(frames.images, by_name.images[::5])


def test_sim_missing_image_and_bad_steering_are_named(tmp_path: Path) -> None:
    (tmp_path / "driving_log.csv").write_text("C:\\rec\\IMG\\center_1.jpg, l, r, 0.1, 0, 0, 1\n")
    with pytest.raises(DflError, match=r"driving_log\.csv:1.*center_1\.jpg"):
        load_frames(tmp_path, fmt="sim", cache=False)
    (tmp_path / "driving_log.csv").write_text("a.jpg, l, r, 3.5, 0, 0, 1\n")
    with pytest.raises(DflError, match=r"driving_log\.csv:1.*outside"):
        load_frames(tmp_path, fmt="sim", cache=False)


# ---- dispatch, preprocessing, Frames, transforms -------------------------------------------


def test_unknown_format_is_named() -> None:
    with pytest.raises(DflError, match="'tfrecord'"):
        load_frames(HMB, fmt="tfrecord")


def test_crop_is_bottom_centre_of_320x240_at_size_200() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(240, 320), dtype=np.uint8)
    crop = crop_to_input(image, (200, 200))
    np.testing.assert_array_equal(crop[0], image[40:240, 60:260])


def test_small_inputs_see_the_same_field_of_view() -> None:
    assert resize_shape((200, 200)) == (320, 240)
    assert resize_shape((64, 64)) == (102, 77)
    # A smooth scene: the 64x64 input is the 200x200 one at lower resolution.
    ys, xs = np.mgrid[0:480, 0:640]
    scene = (127 + 60 * np.sin(xs / 40.0) + 60 * np.cos(ys / 55.0)).astype(np.uint8)
    big = crop_to_input(scene, (200, 200))[0].astype(np.float32)
    small = crop_to_input(scene, (64, 64))[0].astype(np.float32)
    shrunk = cv2.resize(big, (64, 64), interpolation=cv2.INTER_AREA)
    assert np.abs(shrunk - small).mean() < 3.0


def test_frames_subset_keeps_group_names() -> None:
    frames = load_frames(NPZ, fmt="npz", size=32, cache=False)
    sub = frames.subset(np.array([5, 0]))
    np.testing.assert_array_equal(sub.images, frames.images[[5, 0]])
    np.testing.assert_array_equal(sub.groups, [1, 0])
    assert sub.group_names == frames.group_names and len(sub) == 2
    assert len(frames.subset(frames.groups == 1)) == 2


def test_to_float_scales_to_unit_interval() -> None:
    batch = torch.tensor([[[[0, 51, 255]]]], dtype=torch.uint8)
    out = to_float(batch)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, torch.tensor([[[[0.0, 0.2, 1.0]]]]))


def test_augment_is_off_by_default_and_reproducible() -> None:
    images = torch.rand(16, 1, 8, 8, generator=torch.Generator().manual_seed(1))
    angles = torch.linspace(-0.5, 0.5, 16)
    same_images, same_angles = augment(images, angles, torch.Generator().manual_seed(0))
    torch.testing.assert_close(same_images, images)
    torch.testing.assert_close(same_angles, angles)

    out_a = augment(images, angles, torch.Generator().manual_seed(3), flip=True, brightness=0.3)
    out_b = augment(images, angles, torch.Generator().manual_seed(3), flip=True, brightness=0.3)
    torch.testing.assert_close(out_a[0], out_b[0])
    flipped_images, flipped_angles = augment(images, angles, torch.Generator().manual_seed(3), flip=True)
    mirrored = flipped_angles == -angles
    assert 0 < int(mirrored.sum()) < 16
    torch.testing.assert_close(flipped_images[mirrored], images[mirrored].flip(-1))
    torch.testing.assert_close(flipped_images[~mirrored], images[~mirrored])
    assert float(out_a[0].min()) >= 0.0 and float(out_a[0].max()) <= 1.0
