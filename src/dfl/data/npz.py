"""Reader for FADNet's ``.npz`` label archives (Gazebo and Carla releases).

Each archive holds two equal-length arrays: ``file_names`` (image paths
relative to the data root, the folder the archive sits in) and
``ground_truths`` (steering angles in radians). FADNet ships one archive per
silo plus train/test archives; each archive read becomes one group.

The root is either a folder (every ``*.npz`` in it, sorted by name) or a
single ``.npz`` file.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path, PureWindowsPath

import numpy as np

from dfl.data.frames import Listing
from dfl.errors import DflError

FILE_KEY = "file_names"
ANGLE_KEY = "ground_truths"


def read_archive(archive: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(file_names, ground_truths)`` from one archive, checked for shape.

    Raises:
        DflError: a missing key, unequal lengths, or object arrays (which
            would need pickle, and so could run code from the file).
    """
    try:
        with np.load(archive, allow_pickle=False) as data:
            arrays = {key: data[key] for key in (FILE_KEY, ANGLE_KEY) if key in data.files}
            present = list(data.files)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        # ValueError is also what numpy raises for object arrays under allow_pickle=False.
        raise DflError(f"{archive}: cannot read archive: {exc}") from None
    missing = [key for key in (FILE_KEY, ANGLE_KEY) if key not in arrays]
    if missing:
        raise DflError(f"{archive}: archive has no {', '.join(missing)} array (has {present})")
    names = arrays[FILE_KEY].reshape(-1)
    angles = np.asarray(arrays[ANGLE_KEY], dtype=np.float64).reshape(-1)
    if len(names) != len(angles):
        raise DflError(f"{archive}: {len(names)} {FILE_KEY} but {len(angles)} {ANGLE_KEY}")
    return names, angles


def list_npz(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the frames named by one archive or a folder of archives.

    Args:
        root: a ``.npz`` file or a folder holding ``.npz`` files.
        skip_corrupt: drop frames with a non-finite angle instead of refusing.

    Raises:
        DflError: no archives, a malformed archive, an image that does not
            exist, or a non-finite angle (naming archive and index).
    """
    if root.is_file():
        archives, data_root = [root], root.parent
    elif root.is_dir():
        archives, data_root = sorted(root.glob("*.npz")), root
        if not archives:
            raise DflError(f"{root}: no .npz archives in folder")
    else:
        raise DflError(f"{root}: no such file or folder")

    paths: list[Path] = []
    angles: list[float] = []
    groups: list[int] = []
    num_bad = 0
    for group, archive in enumerate(archives):
        names, values = read_archive(archive)
        for index, (name, angle) in enumerate(zip(names, values)):
            if not math.isfinite(angle):
                if not skip_corrupt:
                    raise DflError(f"{archive}: {ANGLE_KEY}[{index}] = {angle} is not finite")
                num_bad += 1
                continue
            # Archives made on Windows carry backslashes; PureWindowsPath reads both kinds.
            path = data_root.joinpath(*PureWindowsPath(str(name)).parts)
            if not path.is_file():
                raise DflError(f"{archive}: {FILE_KEY}[{index}] = {str(name)!r} not found under {data_root}")
            paths.append(path)
            angles.append(float(angle))
            groups.append(group)
    return Listing(
        paths=paths,
        angles=np.asarray(angles, dtype=np.float32),
        groups=np.asarray(groups, dtype=np.int64),
        group_names=tuple(archive.stem for archive in archives),
        cache_dir=data_root,
        num_bad_labels=num_bad,
    )
