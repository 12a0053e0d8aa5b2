"""Reader for FADNet's ``.npz`` archives (the Gazebo and Carla releases).

An archive holds ``ground_truths`` (steering angles in radians) and the frames
in one of two forms:

- ``file_names``: image paths relative to the folder the archive sits in;
- ``imgs``: the frames themselves, grayscale, as FADNet's authors release
  them: ``(N, H, W)``, ``(N, 1, H, W)`` or ``(N, H, W, 1)``, ``uint8`` or
  float, pixel values in 0-255 or 0-1 (the range is found from the data).

Each archive read becomes one group. The root is either one ``.npz`` file or a
folder. In a folder, archives named by a number (``0.npz``, ``1.npz``, ...)
are the per-silo archives of the release and are taken in numeric order, so
with ``partition: by_sequence`` archive ``i`` is silo ``i``; any other archive
beside them (the release's pooled ``train.npz``) repeats their frames and is
skipped and named in the log (a warning unless it is the release's own
``train``/``test``/``validation`` archive). A folder without numbered archives is read
whole, sorted by name. Hidden files (``.``) are never archives.

``imgs`` arrays are never loaded whole: :func:`decode_embedded` streams the
archive member in chunks of 4 MB and keeps only frames already
brought to the model input size, so a release of tens of thousands of 200x200
frames costs one pass and the output's memory. The decoded result goes to the
frame cache like any other source, and silos map that file rather than each
holding a copy.
"""

from __future__ import annotations

import logging
import math
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath

import numpy as np

from dfl.data.frames import EmbeddedFrames, Listing
from dfl.data.preprocess import fit_to_input
from dfl.errors import DflError

logger = logging.getLogger(__name__)

FILE_KEY = "file_names"
IMAGE_KEY = "imgs"
ANGLE_KEY = "ground_truths"
CHUNK_BYTES = 4 << 20  # how much of an imgs array is decompressed at a time
POOLED_NAMES = {"train", "test", "validation"}  # the release's pooled copies beside the per-silo archives
_told: set[tuple[Path, int]] = set()  # folders whose skipped archives were already logged

_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


@dataclass(frozen=True)
class ImageArray:
    """What an archive's ``imgs`` header says, checked: frame geometry and pixel type."""

    num_frames: int
    height: int
    width: int
    dtype: np.dtype
    shape: tuple[int, ...]

    @property
    def frame_bytes(self) -> int:
        return self.height * self.width * self.dtype.itemsize


def _frame_geometry(archive: Path, shape: tuple[int, ...]) -> tuple[int, int]:
    if len(shape) == 3:
        return shape[1], shape[2]
    if len(shape) == 4 and shape[1] == 1:
        return shape[2], shape[3]
    if len(shape) == 4 and shape[3] == 1:
        return shape[1], shape[2]
    raise DflError(f"{archive}: {IMAGE_KEY} has shape {shape}; expected grayscale frames "
                   "(N, H, W), (N, 1, H, W) or (N, H, W, 1)")


def _open_image_member(archive: Path, zf: zipfile.ZipFile):
    """Open ``imgs.npy`` inside ``zf`` positioned after its header; return ``(file, ImageArray)``."""
    member = zf.open(f"{IMAGE_KEY}.npy")
    try:
        version = np.lib.format.read_magic(member)
        if version not in _HEADER_READERS:
            raise DflError(f"{archive}: {IMAGE_KEY} is in .npy format {version}, which this reader does not know")
        shape, fortran, dtype = _HEADER_READERS[version](member)
    except ValueError as exc:
        member.close()
        raise DflError(f"{archive}: {IMAGE_KEY} is not a readable array: {exc}") from None
    except BaseException:
        member.close()
        raise
    if dtype.hasobject or dtype.kind not in "uif":
        member.close()
        raise DflError(f"{archive}: {IMAGE_KEY} has dtype {dtype}; expected uint8 or float pixel values")
    height, width = _frame_geometry(archive, shape)
    if fortran and shape[0] > 1:
        member.close()
        raise DflError(f"{archive}: {IMAGE_KEY} is stored in Fortran order, which cannot be read frame by "
                       "frame; save it with numpy.ascontiguousarray")
    return member, ImageArray(int(shape[0]), int(height), int(width), dtype, shape)


def image_array(archive: Path) -> ImageArray:
    """Read and check the header of ``archive``'s ``imgs`` array (no pixels are read)."""
    with _zip(archive) as zf:
        member, header = _open_image_member(archive, zf)
        member.close()
    return header


def _zip(archive: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as exc:
        raise DflError(f"{archive}: cannot read archive: {exc}") from None


def _chunks(archive: Path) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(first row, frames (n, H, W))`` over the whole ``imgs`` array, a few MB at a time."""
    with _zip(archive) as zf:
        member, header = _open_image_member(archive, zf)
        with member:
            rows_per_chunk = max(1, CHUNK_BYTES // header.frame_bytes)
            for start in range(0, header.num_frames, rows_per_chunk):
                count = min(rows_per_chunk, header.num_frames - start)
                try:
                    data = member.read(count * header.frame_bytes)
                except (OSError, EOFError, zlib.error, zipfile.BadZipFile) as exc:
                    raise DflError(f"{archive}: {IMAGE_KEY} is damaged near frame {start}: {exc}") from None
                if len(data) != count * header.frame_bytes:
                    raise DflError(f"{archive}: {IMAGE_KEY} ends at frame {start + len(data) // header.frame_bytes} "
                                   f"of {header.num_frames} (truncated)")
                # The header's dtype, byte order included, is what the raw bytes are in.
                yield start, np.frombuffer(data, dtype=header.dtype).reshape(count, header.height, header.width)


def pixel_scale(archive: Path, header: ImageArray) -> tuple[float, str]:
    """Return the factor that brings ``imgs`` to 0-255, and the range found, in words.

    ``uint8`` needs no look at the data. Other types are scanned once: values
    must be finite and within 0-255; if none exceeds 1 they are taken as 0-1.
    """
    if header.dtype == np.uint8:
        return 1.0, "0-255"
    low, high = math.inf, -math.inf
    for start, chunk in _chunks(archive):
        if chunk.dtype.kind == "f" and not np.isfinite(chunk).all():
            bad = start + int(np.flatnonzero(~np.isfinite(chunk).reshape(len(chunk), -1).all(axis=1))[0])
            raise DflError(f"{archive}: {IMAGE_KEY}[{bad}] has non-finite pixel values")
        low, high = min(low, float(chunk.min())), max(high, float(chunk.max()))
    if low < 0 or high > 255:
        raise DflError(f"{archive}: {IMAGE_KEY} values span {low:g}..{high:g}; expected 0-255 or 0-1")
    if header.dtype.kind == "f" and high <= 1.0:
        return 255.0, "0-1"
    return 1.0, "0-255"


def decode_embedded(embedded: tuple[EmbeddedFrames, ...], size: tuple[int, int], channels: int) -> np.ndarray:
    """Read the listed archive rows into ``uint8`` ``(N, 1, H, W)`` at the model input ``size``.

    Raises:
        DflError: RGB asked of grayscale frames, or an archive whose
            ``imgs`` is damaged or out of range (naming archive and key).
    """
    if channels != 1:
        raise DflError(f"{embedded[0].archive}: {IMAGE_KEY} holds grayscale frames; set data.channels: 1")
    images = np.zeros((sum(len(e.rows) for e in embedded), 1, *size), dtype=np.uint8)
    out = 0
    for entry in embedded:
        header = image_array(entry.archive)
        scale, found = pixel_scale(entry.archive, header)
        how = "resized" if header.height == header.width else "resized and cropped"
        logger.info("%s: %s %s %s in %s, grayscale, %s to %dx%d", entry.archive, IMAGE_KEY, header.shape,
                    header.dtype, found, how, *size)
        rows = entry.rows
        for start, chunk in _chunks(entry.archive):
            lo, hi = np.searchsorted(rows, [start, start + len(chunk)])
            for row in rows[lo:hi]:
                frame = chunk[row - start]
                if frame.dtype != np.uint8:
                    frame = np.clip(np.rint(frame.astype(np.float32) * scale), 0, 255).astype(np.uint8)
                images[out] = fit_to_input(frame, size)
                out += 1
    assert out == len(images)
    return images


def _angles(archive: Path, raw: np.ndarray) -> np.ndarray:
    if raw.dtype.kind not in "fiu":
        raise DflError(f"{archive}: {ANGLE_KEY} has dtype {raw.dtype}; expected numbers (radians)")
    if raw.ndim > 2 or (raw.ndim == 2 and raw.shape[1] != 1):
        raise DflError(f"{archive}: {ANGLE_KEY} has shape {raw.shape}; expected (N,) or (N, 1)")
    return np.asarray(raw, dtype=np.float64).reshape(-1)


def read_archive(archive: Path) -> tuple[np.ndarray | None, np.ndarray, ImageArray | None]:
    """Return ``(file_names or None, ground_truths, imgs header or None)`` from one archive, checked.

    Exactly one of ``file_names`` and ``imgs`` is present. Only the labels and
    file names are read; ``imgs`` pixels are left in the archive.

    Raises:
        DflError: a missing key, unequal lengths, a wrong shape or type, or
            object arrays (which would need pickle, and so could run code
            from the file).
    """
    try:
        with np.load(archive, allow_pickle=False) as data:
            present = list(data.files)
            names = data[FILE_KEY] if FILE_KEY in present else None
            raw = data[ANGLE_KEY] if ANGLE_KEY in present else None
    except (OSError, ValueError, EOFError, zlib.error, zipfile.BadZipFile) as exc:
        # ValueError is also what numpy raises for object arrays under allow_pickle=False.
        raise DflError(f"{archive}: cannot read archive: {exc}") from None
    if raw is None:
        raise DflError(f"{archive}: archive has no {ANGLE_KEY} array (has {present})")
    has_images = IMAGE_KEY in present
    if names is None and not has_images:
        raise DflError(f"{archive}: archive has neither {FILE_KEY} nor {IMAGE_KEY} (has {present})")
    if names is not None and has_images:
        raise DflError(f"{archive}: archive has both {FILE_KEY} and {IMAGE_KEY}; keep one")
    angles = _angles(archive, raw)
    header = image_array(archive) if has_images else None
    count, key = (header.num_frames, IMAGE_KEY) if header else (names.size, FILE_KEY)
    if count != len(angles):
        raise DflError(f"{archive}: {count} {key} but {len(angles)} {ANGLE_KEY}")
    if names is not None:
        if names.dtype.kind not in "US":
            raise DflError(f"{archive}: {FILE_KEY} has dtype {names.dtype}; expected strings")
        names = names.reshape(-1)
    return names, angles, header


def _archives_in(root: Path) -> list[Path]:
    archives = [p for p in root.glob("*.npz") if not p.name.startswith(".")]
    if not archives:
        raise DflError(f"{root}: no .npz archives in folder")
    numbered = sorted((p for p in archives if p.stem.isdigit()), key=lambda p: int(p.stem))
    if numbered and len(numbered) < len(archives):
        skipped = sorted(p.stem for p in archives if not p.stem.isdigit())
        # The release's own pooled archive is expected; anything else may be data the user meant to use.
        level = logging.INFO if set(skipped) <= POOLED_NAMES else logging.WARNING
        if (root, level) not in _told:
            _told.add((root, level))
            logger.log(level, "%s: reading the %d numbered per-silo archives; skipping %s (pooled copies)",
                       root, len(numbered), ", ".join(f"{name}.npz" for name in skipped))
    return numbered or sorted(archives)


def list_npz(root: Path, *, skip_corrupt: bool = False) -> Listing:
    """List the frames of one archive or a folder of archives.

    Args:
        root: a ``.npz`` file or a folder holding ``.npz`` files.
        skip_corrupt: drop frames with a non-finite angle instead of refusing.

    Raises:
        DflError: no archives, a malformed archive, archives of both forms
            in one folder, an image that does not exist, or a non-finite
            angle (naming archive and index).
    """
    if root.is_file():
        archives, data_root = [root], root.parent
    elif root.is_dir():
        archives, data_root = _archives_in(root), root
    else:
        raise DflError(f"{root}: no such file or folder")

    paths: list[Path] = []
    embedded: list[EmbeddedFrames] = []
    angles: list[np.ndarray] = []
    groups: list[np.ndarray] = []
    num_bad = 0
    for group, archive in enumerate(archives):
        names, values, header = read_archive(archive)
        if (header is None and embedded) or (header is not None and paths):
            raise DflError(f"{archive}: mixes {IMAGE_KEY} and {FILE_KEY} archives in one folder; "
                           f"keep one form per folder")
        finite = np.isfinite(values)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            if not skip_corrupt:
                raise DflError(f"{archive}: {ANGLE_KEY}[{bad}] = {values[bad]} is not finite")
            num_bad += int((~finite).sum())
        rows = np.flatnonzero(finite).astype(np.int64)
        if header is not None:
            embedded.append(EmbeddedFrames(archive=archive, key=IMAGE_KEY, rows=rows))
        else:
            for index in rows:
                # Archives made on Windows carry backslashes; PureWindowsPath reads both kinds.
                path = data_root.joinpath(*PureWindowsPath(str(names[index])).parts)
                if not path.is_file():
                    raise DflError(f"{archive}: {FILE_KEY}[{index}] = {str(names[index])!r} not found under "
                                   f"{data_root}")
                paths.append(path)
        angles.append(values[rows])
        groups.append(np.full(len(rows), group, dtype=np.int64))
    return Listing(
        paths=paths,
        angles=np.concatenate(angles).astype(np.float32),
        groups=np.concatenate(groups),
        group_names=tuple(archive.stem for archive in archives),
        cache_dir=data_root,
        num_bad_labels=num_bad,
        embedded=tuple(embedded),
    )
