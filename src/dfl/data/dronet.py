"""Reader for the DroNet / Udacity folder layout.

A root holds one folder per recording (experiment)::

    root/
      HMB_1/images/1479424215880976321.jpg ...
      HMB_1/sync_steering.txt     # '#' header, then one row per image
      HMB_2/...

Column 0 of ``sync_steering.txt`` is the steering angle in radians; rows pair
with the images sorted by the first integer in their file names. A root that
is itself an experiment folder is read as a single experiment.

DroNet's own reader pairs rows and images silently even when their counts
differ; this one refuses. It also refuses what would otherwise be read wrong
without a sound: rows that do not parse exactly (``;`` separators, decimal
commas, ragged columns), empty or header-only label files, and angles too
large to be radians. Hidden files in ``images/`` (``.DS_Store``, macOS ``._``
resource forks, editor swap files) are not frames and are ignored.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np

from dfl.data.frames import Listing
from dfl.errors import DflError

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".bmp"})
LABEL_FILE = "sync_steering.txt"
IMAGE_DIR = "images"

_FIRST_INT = re.compile(r"\d+")
_DECIMAL_COMMA = re.compile(r"[-+]?\d*,\d+")
_WHOLE_NUMBER = re.compile(r"[-+]?\d+")

# Names starting with these are debris, never frames: hidden files and macOS "._" resource forks (".DS_Store",
# "._0001.jpg", ".0001.jpg.swp"), Office and editor locks and backups ("~$0001.jpg", "#0001.jpg#").
DEBRIS_PREFIXES = (".", "~", "#")
# Folders unzip leaves beside experiments on macOS archives; like hidden folders, never an experiment.
DEBRIS_FOLDERS = frozenset({"__MACOSX"})

# Plausibility bound on a steering angle in radians, which is within a few radians: road-wheel angles stay
# under about 0.7 rad (40 degrees), and the steering-wheel angles of the Udacity drives (HMB_3 in tests/data)
# within about 1 rad. One full turn of the wheel either way, 2*pi, keeps a wide margin over both (only a wheel
# held near full lock passes it), yet ordinary turns written in degrees (7 degrees and up) and garbage such as
# 1e6 exceed it, so beyond it a value is refused rather than trained on.
MAX_ABS_ANGLE_RAD = 2 * math.pi
# A label file whose out-of-range angles all lie within this many units reads as degrees, not as garbage.
DEGREES_LIMIT = 360.0


def refuse_semicolons(where: str, text: str) -> None:
    """Refuse a row of a comma-separated file that uses ``;`` between columns.

    Spreadsheets in decimal-comma locales write ``-0,017;0;0``; read with ','
    that is -0 and garbage, so the row is refused before any number is read.
    Shared with :mod:`dfl.data.sim`, so both readers explain it the same way.
    """
    if ";" in text:
        raise DflError(
            f"{where}: ';' separates the columns (a decimal-comma locale?); "
            "write ',' between columns and '.' in decimals"
        )


def number_hint(text: str) -> str:
    """A short reason why ``text`` (a field or a row) does not read as comma-separated numbers, or ``""``."""
    if _DECIMAL_COMMA.fullmatch(text):
        return " (a decimal comma? write decimals with '.')"
    if any(char.isspace() for char in text):
        return " (separate columns with ',')"
    return ""


def is_experiment(folder: Path) -> bool:
    """Whether ``folder`` looks like one experiment (has images/ or the label file)."""
    return (folder / IMAGE_DIR).is_dir() or (folder / LABEL_FILE).is_file()


def sort_by_first_int(paths: list[Path]) -> list[Path]:
    """Sort image paths by the first integer in their file names (DroNet's order).

    Raises:
        DflError: a file name holds no digits, so it has no place in the order.
    """
    keys = []
    for path in paths:
        match = _FIRST_INT.search(path.name)
        if match is None:
            raise DflError(f"{path}: image file name has no number to sort by")
        # The name breaks ties so the order never depends on the file system.
        keys.append((int(match.group()), path.name))
    return [path for _, path in sorted(zip(keys, paths))]


def read_text_lines(path: Path) -> list[str]:
    """Return the lines of a UTF-8 text file (a byte-order mark is dropped).

    Raises:
        DflError: the file cannot be read or is not UTF-8 text (UTF-16 from a spreadsheet, a binary file).
    """
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise DflError(f"{path}: not UTF-8 text (byte {exc.start} cannot be decoded)") from None
    except OSError as exc:
        raise DflError(f"{path}: cannot read ({exc.strerror or exc})") from None


def parse_row(label_file: Path, number: int, text: str, first: tuple[int, int] | None) -> float:
    """Return the angle of one data row; every column must be a number.

    ``first`` is ``(line, columns)`` of the first data row, whose column count
    every later row must have; ``None`` for the first row itself.

    Raises:
        DflError: a column that is not a number, or a column count unlike the first row's.
    """
    refuse_semicolons(f"{label_file}:{number}", text)
    fields = [field.strip() for field in text.split(",")]
    if first is not None and len(fields) != first[1]:
        raise DflError(
            f"{label_file}:{number}: {len(fields)} columns but line {first[0]} has {first[1]}"
            f"{number_hint(text) or ' (a decimal comma, or a missing or extra column?)'}"
        )
    values = []
    for column, field in enumerate(fields, start=1):
        try:
            values.append(float(field))
        except ValueError:
            what = "steering angle" if column == 1 else f"column {column}"
            header_hint = " (a header line must start with '#')" if first is None and column == 1 else ""
            raise DflError(
                f"{label_file}:{number}: {what} {field!r} is not a number{number_hint(text) or header_hint}"
            ) from None
    return values[0]


def read_angles(label_file: Path) -> list[tuple[int, float]]:
    """Parse ``sync_steering.txt`` into ``(line number, angle)`` pairs.

    Leading ``#`` lines are the header; blank lines are ignored. Every row must
    parse exactly: all columns numbers, as many as in the first data row.

    Raises:
        DflError: an unreadable, empty or header-only file, or a row that does
            not parse (naming the line).
    """
    rows = []
    angle_texts = []
    first = None
    saw_header = False
    for number, line in enumerate(read_text_lines(label_file), start=1):
        text = line.strip()
        if not text:
            continue
        if not rows and text.startswith("#"):
            saw_header = True
            continue
        rows.append((number, parse_row(label_file, number, text, first)))
        angle_texts.append(text.split(",", 1)[0].strip())
        first = first or (number, text.count(",") + 1)
    if not rows:
        raise DflError(f"{label_file}: {'header only, ' if saw_header else 'empty file, '}no steering rows")
    check_whole_numbers(label_file, rows, angle_texts)
    return rows


def check_whole_numbers(label_file: Path, rows: list[tuple[int, float]], angle_texts: list[str]) -> None:
    """Refuse a file whose every angle is written as a whole number.

    That is what decimal commas look like once ',' splits the columns
    ("-0,017" reads as -0 and 17), and no real steering recording in radians
    is all whole numbers (a straight drive written with decimals, "0.000000",
    is not: only angles written without a decimal point count). One row alone
    is too little to tell.
    """
    if len(rows) > 1 and all(_WHOLE_NUMBER.fullmatch(text) for text in angle_texts):
        raise DflError(
            f"{label_file}:{rows[0][0]}: every steering angle is a whole number ({angle_texts[0]!r}, ...): "
            "decimal commas, or whole degrees? write radians with '.' decimals"
        )


def check_plausible(label_file: Path, rows: list[tuple[int, float]]) -> None:
    """Refuse angles beyond :data:`MAX_ABS_ANGLE_RAD`, naming the first; say so when the set looks like degrees.

    A set looks like degrees when its angles all stay within +-360 and more
    than a stray value or two exceed the bound (at least 2 rows, or 5% of
    them). Implausible angles are refused even under ``skip_corrupt``: they
    come from a unit or parsing mistake, and dropping the large ones would
    quietly keep a set biased to straight driving.
    """
    finite = [(line, angle) for line, angle in rows if math.isfinite(angle)]
    too_big = [(line, angle) for line, angle in finite if abs(angle) > MAX_ABS_ANGLE_RAD]
    if not too_big:
        return
    line, angle = too_big[0]
    peak = max(abs(a) for _, a in finite)
    share = f"{len(too_big)} of {len(finite)} angles exceed 2*pi"
    if peak <= DEGREES_LIMIT and (len(too_big) >= 2 or len(too_big) >= 0.05 * len(finite)):
        advice = f"{share} and none exceeds {DEGREES_LIMIT:g}: they look like degrees, convert them to radians"
    else:
        advice = f"{share} (largest {peak:g})"
    raise DflError(f"{label_file}:{line}: steering angle {angle:g} is not in radians (|angle| > 2*pi); {advice}")


def list_images(image_dir: Path) -> tuple[list[Path], list[str]]:
    """Return the image files of ``image_dir`` in DroNet's order, and the names of other, ignored entries.

    Debris (hidden files, locks, see :data:`DEBRIS_PREFIXES`) is skipped
    without a word. A dangling symbolic link with an image suffix is kept: it
    stands for a frame, and decoding names it (or ``skip_corrupt`` drops it).
    """
    images, others = [], []
    for path in sorted(image_dir.iterdir()):
        if path.name.startswith(DEBRIS_PREFIXES):
            continue
        if path.suffix.lower() in IMAGE_SUFFIXES and not path.is_dir():
            images.append(path)
        else:
            others.append(path.name)
    if others:
        logger.debug("ignoring %d entries of %s that are not images: %s", len(others), image_dir, others[:10])
    return sort_by_first_int(images), others


def list_experiment(folder: Path) -> tuple[list[Path], list[tuple[int, float]]]:
    """Return the sorted images of one experiment and its label rows, checked to pair up."""
    image_dir = folder / IMAGE_DIR
    label_file = folder / LABEL_FILE
    if not image_dir.is_dir():
        raise DflError(f"{folder}: experiment folder has no {IMAGE_DIR}/ folder")
    if not label_file.is_file():
        raise DflError(f"{folder}: experiment folder has no {LABEL_FILE}")
    images, others = list_images(image_dir)
    rows = read_angles(label_file)
    if len(rows) != len(images):
        ignored = ""
        if others:
            names = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
            suffixes = "/".join(sorted(IMAGE_SUFFIXES))
            ignored = f" (ignored {len(others)} entries that are not {suffixes} files: {names})"
        raise DflError(
            f"{label_file}: {len(rows)} steering rows but {len(images)} images in {image_dir}{ignored}"
        )
    check_plausible(label_file, rows)
    return images, rows


def list_dronet(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the frames of a DroNet-layout root (or of one experiment folder).

    Args:
        root: folder of experiment folders, or one experiment folder.
        skip_corrupt: drop frames with a non-finite angle instead of refusing.

    Raises:
        DflError: missing ``images/`` or label file, a label file that does
            not parse, a count mismatch, an angle beyond 2*pi either way, or
            a non-finite angle (naming the file and line).
    """
    if not root.is_dir():
        raise DflError(f"{root}: not a folder")
    if is_experiment(root):
        folders = [root]
    else:
        # Hidden folders hold our cache (and editors' debris), never experiments; nor does unzip's __MACOSX.
        folders = sorted(
            p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and p.name not in DEBRIS_FOLDERS
        )
        if not folders:
            raise DflError(f"{root}: no experiment folders (each needs {IMAGE_DIR}/ and {LABEL_FILE})")

    paths: list[Path] = []
    angles: list[float] = []
    groups: list[int] = []
    num_bad = 0
    for group, folder in enumerate(folders):
        images, rows = list_experiment(folder)
        for image, (line, angle) in zip(images, rows):
            if not math.isfinite(angle):
                if not skip_corrupt:
                    raise DflError(f"{folder / LABEL_FILE}:{line}: steering angle {angle} is not finite")
                num_bad += 1
                continue
            paths.append(image)
            angles.append(angle)
            groups.append(group)
    return Listing(
        paths=paths,
        angles=np.asarray(angles, dtype=np.float32),
        groups=np.asarray(groups, dtype=np.int64),
        group_names=tuple(folder.name for folder in folders),
        cache_dir=root,
        num_bad_labels=num_bad,
    )
