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
differ; this one refuses.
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


def read_angles(label_file: Path) -> list[tuple[int, float]]:
    """Parse ``sync_steering.txt`` into ``(line number, angle)`` pairs.

    Leading ``#`` lines are the header; blank lines are ignored.

    Raises:
        DflError: a row whose first column is not a number.
    """
    rows = []
    with label_file.open() as handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or (not rows and text.startswith("#")):
                continue
            field = text.split(",", 1)[0].strip()
            try:
                rows.append((number, float(field)))
            except ValueError:
                raise DflError(f"{label_file}:{number}: steering angle {field!r} is not a number") from None
    return rows


def list_experiment(folder: Path) -> tuple[list[Path], list[tuple[int, float]]]:
    """Return the sorted images of one experiment and its label rows, checked to pair up."""
    image_dir = folder / IMAGE_DIR
    label_file = folder / LABEL_FILE
    if not image_dir.is_dir():
        raise DflError(f"{folder}: experiment folder has no {IMAGE_DIR}/ folder")
    if not label_file.is_file():
        raise DflError(f"{folder}: experiment folder has no {LABEL_FILE}")
    images = sort_by_first_int([p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES])
    rows = read_angles(label_file)
    if len(rows) != len(images):
        raise DflError(
            f"{label_file}: {len(rows)} steering rows but {len(images)} images in {image_dir}"
        )
    return images, rows


def list_dronet(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the frames of a DroNet-layout root (or of one experiment folder).

    Args:
        root: folder of experiment folders, or one experiment folder.
        skip_corrupt: drop frames with a non-finite angle instead of refusing.

    Raises:
        DflError: missing ``images/`` or label file, count mismatch, or a
            non-finite angle (naming the file and line).
    """
    if not root.is_dir():
        raise DflError(f"{root}: not a folder")
    if is_experiment(root):
        folders = [root]
    else:
        # Hidden folders hold our cache (and editors' debris), never experiments.
        folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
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
