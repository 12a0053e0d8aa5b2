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

Rows must parse exactly: as many columns as the first row (a ``;``-separated
log, decimal commas or an unquoted comma in a path shift the columns and are
refused by line), a numeric steering value, and at least one data row.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path, PureWindowsPath

import numpy as np

from dfl.data.dronet import number_hint, refuse_semicolons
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
    # PureWindowsPath splits on both separators, so this is the base name of either kind of path.
    name = PureWindowsPath(field).name
    if not name:
        return None
    as_written = Path(field)
    candidates = [as_written if as_written.is_absolute() else base / as_written]
    candidates += [base / folder / name for folder in IMAGE_FOLDERS]
    for candidate in candidates:
        # A dangling symbolic link is the frame's file, only broken: keep it so that decoding names it
        # (or skip_corrupt drops it) instead of reporting the image as nowhere.
        if candidate.is_file() or (candidate.is_symlink() and not candidate.exists()):
            return candidate
    return None


def read_csv(csv_path: Path) -> list[tuple[int, list[str]]]:
    """Return ``(line, stripped fields)`` for every non-blank CSV row.

    Raises:
        DflError: the file cannot be read, is not UTF-8 text, or is not CSV (an
            unmatched quote, a field over the csv module's size limit).
    """
    rows = []
    try:
        # utf-8-sig: a spreadsheet's byte-order mark would otherwise hide the header's first name.
        with csv_path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            while True:
                line = reader.line_num + 1
                try:
                    row = next(reader)
                except StopIteration:
                    break
                except csv.Error as exc:
                    raise DflError(f"{csv_path}:{line}: not a CSV row ({exc})") from None
                if reader.line_num > line:
                    # Neither CSV shape has multi-line fields: this is a stray quote swallowing the rows after it.
                    raise DflError(f"{csv_path}:{line}: a quoted field runs over several lines (an unmatched '\"'?)")
                if row:
                    rows.append((line, [field.strip() for field in row]))
    except UnicodeDecodeError as exc:
        raise DflError(f"{csv_path}: not UTF-8 text (byte {exc.start} cannot be decoded)") from None
    except OSError as exc:
        raise DflError(f"{csv_path}: cannot read ({exc.strerror or exc})") from None
    return rows


def parse_rows(csv_path: Path) -> list[tuple[int, str, str]]:
    """Return ``(line, image field, steering field)`` per data row of either CSV shape.

    Raises:
        DflError: an empty or header-only file, or a row whose column count
            differs from the first row's or that has no steering column.
    """
    rows = read_csv(csv_path)
    if not rows:
        raise DflError(f"{csv_path}: empty file, no rows")
    first_line, first_fields = rows[0]
    first = [field.lower() for field in first_fields]
    if first[0] == "filename":
        image_col, steer_col = 0, first.index("steering") if "steering" in first else 1
        data = rows[1:]
    elif first[0] == "center":
        image_col, steer_col = 0, 3
        data = rows[1:]
    else:
        image_col, steer_col = 0, 3
        data = rows
    if not data:
        raise DflError(f"{csv_path}: header only, no data rows")
    width = len(first_fields)
    out = []
    for line, fields in data:
        where = f"{csv_path}:{line}"
        if len(fields) != width:
            refuse_semicolons(where, ",".join(fields))
            raise DflError(
                f"{where}: {len(fields)} columns but line {first_line} has {width}"
                " (a decimal comma or an unquoted comma in a path?)"
            )
        if len(fields) <= steer_col:
            refuse_semicolons(where, ",".join(fields))
            raise DflError(f"{where}: expected a steering value in column {steer_col + 1}")
        out.append((line, fields[image_col], fields[steer_col]))
    return out


def list_sim(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the centre-camera frames of a simulator recording.

    Args:
        root: ``driving_log.csv`` / ``labels.csv``, or the folder holding it.
        skip_corrupt: drop rows with a non-finite steering value instead of refusing.

    Raises:
        DflError: a CSV that does not parse (see :func:`parse_rows`), an image
            that cannot be found, or a steering value that is not a number, not
            finite, or outside [-1, 1] (naming file and line).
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
            # Only explained here, on a row that fails: a ';' inside an image path is allowed.
            refuse_semicolons(where, steer_field)
            raise DflError(f"{where}: steering {steer_field!r} is not a number{number_hint(steer_field)}") from None
        if not math.isfinite(steering):
            if not skip_corrupt:
                raise DflError(f"{where}: steering {steering} is not finite")
            num_bad += 1
            continue
        if abs(steering) > 1.0:
            raise DflError(
                f"{where}: steering {steering:g} is outside [-1, 1] (is this a driving log? it stores steering "
                "as a fraction of 25 degrees, not degrees or radians)"
            )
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
