"""Reader for Udacity behavioural-cloning simulator recordings.

Two CSV shapes are accepted:

- ``driving_log.csv`` as the simulator writes it:
  ``center,left,right,steering,throttle,brake,speed``, header optional. Only
  the centre camera is used.
- the cleaned ``labels.csv``: a header ``filename,steering,...``.

Steering is normalised to [-1, 1] with 1 = 25 degrees; frames carry it in
radians, with the simulator's sign convention unchanged. The simulator logs
absolute paths of the recording machine (often Windows ones), so a path that
does not exist as written is looked up by its base name in ``IMG/`` or
``images/`` beside the CSV, or beside the CSV itself.

The root is a CSV file, or a folder holding ``driving_log.csv`` or
``labels.csv``. All frames of one CSV form one group.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path, PureWindowsPath

import numpy as np

from dfl.data.frames import Listing
from dfl.errors import DflError

# The simulator's full-lock steering: 1.0 in the log is 25 degrees.
MAX_STEERING_RAD = math.radians(25.0)
LOG_NAMES = ("driving_log.csv", "labels.csv")
IMAGE_FOLDERS = ("IMG", "images", ".")


def find_csv(root: Path) -> Path:
    """Return the CSV to read for ``root`` (a CSV file or a folder holding one)."""
    if root.is_file():
        return root
    if root.is_dir():
        for name in LOG_NAMES:
            if (root / name).is_file():
                return root / name
        raise DflError(f"{root}: folder has no {' or '.join(LOG_NAMES)}")
    raise DflError(f"{root}: no such file or folder")


def resolve_image(field: str, base: Path) -> Path | None:
    """Find the image a CSV path field names; ``None`` if it is nowhere."""
    as_written = Path(field)
    candidate = as_written if as_written.is_absolute() else base / as_written
    if candidate.is_file():
        return candidate
    # PureWindowsPath splits on both separators, so this is the base name of either kind of path.
    name = PureWindowsPath(field).name
    for folder in IMAGE_FOLDERS:
        candidate = base / folder / name
        if candidate.is_file():
            return candidate
    return None


def parse_rows(csv_path: Path) -> list[tuple[int, str, str]]:
    """Return ``(line, image field, steering field)`` per data row of either CSV shape."""
    with csv_path.open(newline="") as handle:
        rows = [(n, [f.strip() for f in row]) for n, row in enumerate(csv.reader(handle), start=1) if row]
    if not rows:
        raise DflError(f"{csv_path}: no rows")
    first = [field.lower() for field in rows[0][1]]
    if first[0] == "filename":
        image_col, steer_col = 0, first.index("steering") if "steering" in first else 1
        rows = rows[1:]
    elif first[0] == "center":
        image_col, steer_col = 0, 3
        rows = rows[1:]
    else:
        image_col, steer_col = 0, 3
    out = []
    for line, fields in rows:
        if len(fields) <= steer_col:
            raise DflError(f"{csv_path}:{line}: expected a steering value in column {steer_col + 1}")
        out.append((line, fields[image_col], fields[steer_col]))
    return out


def list_sim(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the centre-camera frames of a simulator recording.

    Args:
        root: ``driving_log.csv`` / ``labels.csv``, or the folder holding it.
        skip_corrupt: drop rows with a non-finite steering value instead of refusing.

    Raises:
        DflError: an image that cannot be found, or a steering value that is
            not a number, not finite, or outside [-1, 1] (naming file and line).
    """
    csv_path = find_csv(root)
    base = csv_path.parent
    paths: list[Path] = []
    angles: list[float] = []
    num_bad = 0
    for line, image_field, steer_field in parse_rows(csv_path):
        where = f"{csv_path}:{line}"
        try:
            steering = float(steer_field)
        except ValueError:
            raise DflError(f"{where}: steering {steer_field!r} is not a number") from None
        if not math.isfinite(steering):
            if not skip_corrupt:
                raise DflError(f"{where}: steering {steering} is not finite")
            num_bad += 1
            continue
        if abs(steering) > 1.0:
            raise DflError(f"{where}: steering {steering} is outside [-1, 1] (is this a driving log?)")
        image = resolve_image(image_field, base)
        if image is None:
            raise DflError(f"{where}: image {image_field!r} not found (also looked in IMG/ and images/ under {base})")
        paths.append(image)
        angles.append(steering * MAX_STEERING_RAD)
    return Listing(
        paths=paths,
        angles=np.asarray(angles, dtype=np.float32),
        groups=np.zeros(len(paths), dtype=np.int64),
        group_names=(base.name or csv_path.stem,),
        cache_dir=base,
        num_bad_labels=num_bad,
    )
