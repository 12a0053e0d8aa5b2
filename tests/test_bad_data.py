"""Malformed driving data, by kind: each is refused in one line naming file (and line), or skipped on request.

Every case starts from a copy of a real fixture in tests/data and damages it the way real data gets
damaged: a spreadsheet in a decimal-comma locale, angles in degrees, a 0-byte or dangling image, the
debris macOS and editors leave in ``images/``, a truncated or reshaped CSV.
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from dfl.data import cache as frame_cache
from dfl.data import load_frames
from dfl.errors import DflError

DATA = Path(__file__).parent / "data"
HMB_EXP = DATA / "udacity_hmb3" / "HMB_3_sample"
SIM = DATA / "udacity_sim"
SIZE = 32  # small frames keep every case fast; the checks do not depend on size
NUM_HMB = 32
NUM_SIM = 40


@pytest.fixture
def hmb(tmp_path: Path) -> Path:
    """A writable copy of the HMB_3 experiment (header on line 1, 32 rows on lines 2-33)."""
    dst = tmp_path / "root" / "HMB_3"
    shutil.copytree(HMB_EXP, dst)
    return dst


@pytest.fixture
def sim(tmp_path: Path) -> Path:
    """A writable copy of the simulator recording (driving_log.csv and labels.csv, 40 frames)."""
    dst = tmp_path / "sim"
    shutil.copytree(SIM, dst)
    return dst


@pytest.fixture(scope="module")
def clean_hmb() -> tuple[np.ndarray, np.ndarray]:
    frames = load_frames(HMB_EXP, size=SIZE, cache=False)
    return frames.images, frames.angles


def refused(root: Path, *fragments: str, **kwargs) -> str:
    """Load ``root`` expecting a one-line DflError that contains every fragment; return the message."""
    with pytest.raises(DflError) as info:
        load_frames(root, size=SIZE, **kwargs)
    message = str(info.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


def images_of(exp: Path) -> list[Path]:
    return sorted((exp / "images").iterdir())


def rewrite(path: Path, edit: Callable[[list[str]], list[str]]) -> Path:
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    return path


def set_line(number: int, text: str) -> Callable[[list[str]], list[str]]:
    """An edit that replaces 1-based line ``number``."""
    def edit(lines: list[str]) -> list[str]:
        lines[number - 1] = text
        return lines
    return edit


def locale_row(line: str) -> str:
    """A row as a decimal-comma spreadsheet writes it: ';' between columns, ',' for decimals."""
    return ";".join(field.replace(".", ",") for field in line.split(","))


# ---- dronet: labels that do not parse exactly -----------------------------------------------------------

LABEL_CASES: dict[str, tuple[Callable[[list[str]], list[str]], int, str]] = {
    # name: (edit of sync_steering.txt, line named, fragment of the message)
    "semicolons and decimal commas": (lambda ls: ls[:1] + [locale_row(line) for line in ls[1:]], 2, "';'"),
    "semicolons, dot decimals": (lambda ls: ls[:1] + [line.replace(",", ";") for line in ls[1:]], 2, "';'"),
    "semicolons in one late row": (lambda ls: set_line(20, locale_row(ls[19]))(ls), 20, "';'"),
    "decimal commas, angle column only": (
        lambda ls: ["# angle"] + [line.split(",")[0].replace(".", ",") for line in ls[1:]], 2, "whole number"),
    "decimal comma in one row": (lambda ls: set_line(9, "0,25,0,0,0,0,0")(ls), 9, "7 columns but line 2 has 6"),
    "tab separated": (lambda ls: ls[:1] + [line.replace(",", "\t") for line in ls[1:]], 2, "separate columns"),
    "non-numeric angle": (lambda ls: set_line(12, "left,0,0,0,0,0")(ls), 12, "'left' is not a number"),
    "non-numeric other column": (lambda ls: set_line(30, "0.1,0,fast,0,0,0")(ls), 30, "column 3 'fast'"),
    "empty angle cell": (lambda ls: set_line(7, ",0,0,0,0,0")(ls), 7, "is not a number"),
    "too few columns": (lambda ls: set_line(15, "0.1,0,0")(ls), 15, "3 columns but line 2 has 6"),
    "too many columns": (lambda ls: set_line(33, ls[32] + ",0")(ls), 33, "7 columns"),
    "header without #": (lambda ls: ["angle,torque,speed,lat,long,alt"] + ls[1:], 1, "must start with '#'"),
    "whole-number angles": (lambda ls: ls[:1] + [f"{round(float(line.split(',')[0]))},0" for line in ls[1:]],
                            2, "whole number"),
}


@pytest.mark.parametrize("case", list(LABEL_CASES))
def test_label_row_that_does_not_parse_is_refused_with_line(case: str, hmb: Path) -> None:
    edit, line, fragment = LABEL_CASES[case]
    label = rewrite(hmb / "sync_steering.txt", edit)
    refused(hmb, f"{label}:{line}:", fragment, cache=False)
    # Not a corrupt frame but a malformed file: skipping would not make it right.
    refused(hmb, f"{label}:{line}:", cache=False, skip_corrupt=True)


@pytest.mark.parametrize("text, fragment", [
    ("", "empty file"),
    ("\n  \n\n", "empty file"),
    ("# angle,torque,speed,lat,long,alt\n", "header only"),
    ("# recorded 2016\n# angle,torque\n\n", "header only"),
])
def test_empty_or_header_only_label_file_is_refused(text: str, fragment: str, hmb: Path) -> None:
    label = hmb / "sync_steering.txt"
    label.write_text(text)
    message = refused(hmb, str(label), fragment, cache=False)
    assert "steering rows but" not in message  # said plainly, not as a count mismatch


def test_label_file_that_is_not_utf8_is_refused(hmb: Path) -> None:
    label = hmb / "sync_steering.txt"
    label.write_text(label.read_text(), encoding="utf-16")  # what some spreadsheets save as "Unicode text"
    refused(hmb, str(label), "not UTF-8", cache=False)


def test_byte_order_mark_is_not_part_of_the_header(hmb: Path, clean_hmb) -> None:
    label = hmb / "sync_steering.txt"
    label.write_text(label.read_text(), encoding="utf-8-sig")
    np.testing.assert_array_equal(load_frames(hmb, size=SIZE, cache=False).angles, clean_hmb[1])


# ---- dronet: angles that cannot be radians --------------------------------------------------------------


def in_degrees(lines: list[str]) -> list[str]:
    out = lines[:1]
    for line in lines[1:]:
        angle, rest = line.split(",", 1)
        out.append(f"{math.degrees(float(angle)):.4f},{rest}")
    return out


def test_angles_in_degrees_are_refused_as_degrees(hmb: Path) -> None:
    label = rewrite(hmb / "sync_steering.txt", in_degrees)
    first_big = next(n for n, line in enumerate(label.read_text().splitlines(), start=1)
                     if n > 1 and abs(float(line.split(",")[0])) > 2 * math.pi)
    refused(hmb, f"{label}:{first_big}:", "degrees", cache=False)
    refused(hmb, f"{label}:{first_big}:", "degrees", cache=False, skip_corrupt=True)


@pytest.mark.parametrize("value", ["1e6", "-7.0", "45", "1e300"])
def test_one_implausible_angle_is_refused_naming_line_and_value(value: str, hmb: Path) -> None:
    label = rewrite(hmb / "sync_steering.txt", set_line(17, f"{value},0,0,0,0,0"))
    message = refused(hmb, f"{label}:17:", f"{float(value):g}", "2*pi", cache=False)
    assert "degrees" not in message  # one stray value in 32 is garbage, not a unit


def test_large_but_possible_angles_are_kept(hmb: Path) -> None:
    # A steering wheel near a full turn (6 rad) is unusual, not impossible: the bound is 2*pi, not 1.
    rewrite(hmb / "sync_steering.txt", set_line(5, "6.0,0,0,0,0,0"))
    frames = load_frames(hmb, size=SIZE, cache=False)
    assert frames.angles[3] == pytest.approx(6.0)


# ---- images: 0 bytes, dangling links --------------------------------------------------------------------


def empty_image(exp: Path, index: int) -> Path:
    victim = images_of(exp)[index]
    victim.write_bytes(b"")
    return victim


def dangle(exp: Path, index: int) -> Path:
    victim = images_of(exp)[index]
    victim.unlink()
    victim.symlink_to(exp / "moved-away" / victim.name)
    return victim


DAMAGE = {"0-byte image": (empty_image, "empty file"), "dangling symlink": (dangle, "dangling symbolic link")}


@pytest.mark.parametrize("cache", [True, False])
@pytest.mark.parametrize("kind", list(DAMAGE))
def test_damaged_image_is_refused_naming_the_file(kind: str, cache: bool, hmb: Path) -> None:
    damage, fragment = DAMAGE[kind]
    victim = damage(hmb, 6)
    refused(hmb, str(victim), fragment, cache=cache)


@pytest.mark.parametrize("cache", [True, False])
@pytest.mark.parametrize("kind", list(DAMAGE))
def test_damaged_image_is_skipped_under_skip_corrupt(kind: str, cache: bool, hmb: Path, clean_hmb,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    damage, _ = DAMAGE[kind]
    victim = damage(hmb, 6)
    with caplog.at_level(logging.WARNING, logger="dfl.data"):
        frames = load_frames(hmb, size=SIZE, cache=cache, skip_corrupt=True)
    keep = [i for i in range(NUM_HMB) if i != 6]
    assert len(frames) == NUM_HMB - 1
    np.testing.assert_array_equal(frames.images, clean_hmb[0][keep])
    np.testing.assert_array_equal(frames.angles, clean_hmb[1][keep])
    assert "skipped 1 corrupt frames" in caplog.text
    if cache:  # the cached skip-corrupt entry must not stand in for a strict load
        refused(hmb, str(victim))


def test_both_kinds_of_damage_together_are_counted(hmb: Path, caplog: pytest.LogCaptureFixture) -> None:
    empty_image(hmb, 0)
    dangle(hmb, 31)
    message = refused(hmb, cache=False)
    assert "(and 1 more)" in message
    with caplog.at_level(logging.WARNING, logger="dfl.data"):
        assert len(load_frames(hmb, size=SIZE, skip_corrupt=True)) == NUM_HMB - 2
    assert "skipped 2 corrupt frames" in caplog.text


# ---- images/: hidden files and other debris -------------------------------------------------------------


def test_hidden_files_and_editor_debris_are_not_images(hmb: Path, clean_hmb) -> None:
    folder = hmb / "images"
    names = [path.name for path in images_of(hmb)]
    (folder / ".DS_Store").write_bytes(b"\0\0\0\1Bud1")
    for name in names[:5]:
        (folder / f"._{name}").write_bytes(b"\0\5\26\7 AppleDouble")  # macOS resource forks
    (folder / f".{names[7]}.swp").write_bytes(b"b0VIM")
    (folder / f"~${names[8]}").write_bytes(b"lock")
    (folder / f"#{names[9]}#").write_bytes(b"autosave")
    (folder / f"{names[10]}~").write_bytes(b"backup")
    (folder / ".thumbnails").mkdir()
    (folder / ".thumbnails" / names[0]).write_bytes(b"")
    frames = load_frames(hmb, size=SIZE, cache=False)
    np.testing.assert_array_equal(frames.images, clean_hmb[0])
    np.testing.assert_array_equal(frames.angles, clean_hmb[1])


def test_macos_zip_debris_beside_experiments_is_ignored(hmb: Path) -> None:
    debris = hmb.parent / "__MACOSX" / "HMB_3"
    debris.mkdir(parents=True)
    (debris / "._sync_steering.txt").write_bytes(b"\0\5\26\7")
    assert len(load_frames(hmb.parent, size=SIZE, cache=False)) == NUM_HMB


def test_count_mismatch_names_the_ignored_non_image_files(hmb: Path) -> None:
    (hmb / "images" / "notes.txt").write_text("bad weather\n")
    images_of(hmb)[3].rename(hmb / "images" / "1479425441182877835.tiff")
    refused(hmb, str(hmb / "sync_steering.txt"), "32 steering rows but 31 images", "notes.txt",
            "1479425441182877835.tiff", cache=False)


# ---- sim: CSVs that do not parse exactly ----------------------------------------------------------------


def sim_locale(lines: list[str]) -> list[str]:
    return [";".join([*fields[:3], *(f.replace(".", ",") for f in fields[3:])])
            for fields in (line.split(",") for line in lines)]


def set_field(number: int, column: int, text: str) -> Callable[[list[str]], list[str]]:
    """An edit that replaces the text of 0-based ``column`` on 1-based line ``number`` of a CSV."""
    def edit(lines: list[str]) -> list[str]:
        fields = lines[number - 1].split(",")
        fields[column] = text
        lines[number - 1] = ",".join(fields)
        return lines
    return edit


SIM_CASES: dict[str, tuple[str, Callable[[list[str]], list[str]], int, str]] = {
    # name: (CSV, edit, line named, fragment of the message)
    "semicolons and decimal commas": ("driving_log.csv", sim_locale, 1, "';'"),
    "semicolons, dot decimals": ("driving_log.csv", lambda ls: [line.replace(",", ";") for line in ls], 1, "';'"),
    "labels.csv with semicolons": ("labels.csv", lambda ls: [line.replace(",", ";") for line in ls], 1, "';'"),
    "semicolons in one late row": ("driving_log.csv", lambda ls: set_line(25, sim_locale([ls[24]])[0])(ls),
                                   25, "';'"),
    "unquoted decimal comma": ("driving_log.csv", set_field(6, 3, "-0,5"), 6, "8 columns but line 1 has 7"),
    "quoted decimal comma": ("labels.csv", set_field(4, 1, '"0,5"'), 4, "decimal comma"),
    "non-numeric steering": ("driving_log.csv", set_field(8, 3, "x"), 8, "'x' is not a number"),
    "empty steering": ("labels.csv", set_field(19, 1, ""), 19, "'' is not a number"),
    "too few columns": ("driving_log.csv", lambda ls: set_line(11, ",".join(ls[10].split(",")[:3]))(ls),
                        11, "3 columns but line 1 has 7"),
    "header-less short rows": ("driving_log.csv", lambda ls: [",".join(line.split(",")[:2]) for line in ls[1:]],
                               1, "column 4"),
    "unmatched quote": ("driving_log.csv", lambda ls: set_line(14, '"' + ls[13])(ls), 14, "quoted field"),
    "steering in degrees": ("labels.csv", set_field(3, 1, "12.5"), 3, "outside [-1, 1]"),
}


@pytest.mark.parametrize("case", list(SIM_CASES))
def test_sim_row_that_does_not_parse_is_refused_with_line(case: str, sim: Path) -> None:
    name, edit, line, fragment = SIM_CASES[case]
    csv_path = rewrite(sim / name, edit)
    refused(csv_path, f"{csv_path}:{line}:", fragment, fmt="sim", cache=False)


@pytest.mark.parametrize("name", ["driving_log.csv", "labels.csv"])
def test_sim_empty_or_header_only_csv_is_refused(name: str, sim: Path) -> None:
    csv_path = sim / name
    header = csv_path.read_text().splitlines()[0]
    csv_path.write_text(header + "\n")
    refused(csv_path, str(csv_path), "header only", fmt="sim", cache=False)
    csv_path.write_text("\n\n")
    refused(csv_path, str(csv_path), "empty file", fmt="sim", cache=False)


def test_sim_csv_that_is_not_utf8_is_refused(sim: Path) -> None:
    csv_path = sim / "driving_log.csv"
    csv_path.write_text(csv_path.read_text(), encoding="utf-16")
    refused(csv_path, str(csv_path), "not UTF-8", fmt="sim", cache=False)


def test_sim_byte_order_mark_keeps_the_header(sim: Path) -> None:
    csv_path = sim / "labels.csv"
    csv_path.write_text(csv_path.read_text(), encoding="utf-8-sig")
    assert len(load_frames(csv_path, fmt="sim", size=SIZE, cache=False)) == NUM_SIM


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_sim_damaged_image_is_refused_or_skipped(kind: str, sim: Path) -> None:
    damage, fragment = DAMAGE[kind]
    victim = damage(sim, 3)  # images/ sorts centre frames by time, as the log lists them
    refused(sim, str(victim), fragment, fmt="sim")
    assert len(load_frames(sim, fmt="sim", size=SIZE, skip_corrupt=True)) == NUM_SIM - 1


# ---- cache ----------------------------------------------------------------------------------------------


def test_cache_entry_of_the_wrong_shape_is_decoded_again(hmb: Path, clean_hmb) -> None:
    load_frames(hmb, size=SIZE)
    (entry,) = (hmb / frame_cache.CACHE_DIR).glob("*.npy")
    np.save(entry, np.zeros((3, 1, SIZE, SIZE), dtype=np.uint8))
    np.testing.assert_array_equal(load_frames(hmb, size=SIZE).images, clean_hmb[0])
